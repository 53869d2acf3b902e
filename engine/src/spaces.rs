//! The coordinate spaces of marus, in one list, and how transforms between them are named.
//!
//! A transform is named for what it does to a point: `p_in_base = base_from_probe * p_in_probe`.
//! Adjacent names cancel, so a chain can be checked by eye:
//!
//! ```text
//! volume_from_image = volume_from_object * object_from_base * base_from_probe * probe_from_image
//! ```
//!
//! | space       | what it is                                                        | unit        |
//! |-------------|-------------------------------------------------------------------|-------------|
//! | `image`     | ultrasound pixels: x = column (lateral), y = row (axial, depth)   | pixel       |
//! | `probe`     | the probe housing (PLUS: `Probe`)                                 | mm          |
//! | `flange`    | the robot flange                                                  | mm          |
//! | `base`      | the robot base                                                    | mm          |
//! | `camera`    | the RGB-D camera (colour optical frame: x right, y down, z ahead) | mm          |
//! | `aruco`     | the ArUco board fixed to the robot base                           | mm          |
//! | `object`    | the patient/phantom at the start of the sweep                     | mm          |
//! | `reference` | whatever space the volume is compounded in (PLUS: `Reference`)    | mm          |
//! | `volume`    | voxel index (continuous; voxel centres at integers)               | voxel       |
//!
//! `probe_from_image` is affine (it carries the mm-per-pixel scale, like PLUS's `ImageToProbe`); all other
//! transforms between physical spaces are rigid. PLUS names the same things `ImageToProbe`,
//! `ProbeToTracker`; the file readers convert at the boundary, once: PLUS `AToB` is marus `b_from_a`.

/// A named coordinate space, for messages and reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Space {
    /// Ultrasound pixels.
    Image,
    /// The probe housing.
    Probe,
    /// The robot flange.
    Flange,
    /// The robot base.
    Base,
    /// The RGB-D camera's colour optical frame.
    Camera,
    /// The ArUco board fixed to the robot base.
    Aruco,
    /// The scanned object at the start of the sweep.
    Object,
    /// The space the volume is compounded in.
    Reference,
    /// Voxel indices.
    Volume,
}

impl Space {
    /// The name used in transform names (`base_from_probe`).
    pub fn name(self) -> &'static str {
        match self {
            Space::Image => "image",
            Space::Probe => "probe",
            Space::Flange => "flange",
            Space::Base => "base",
            Space::Camera => "camera",
            Space::Aruco => "aruco",
            Space::Object => "object",
            Space::Reference => "reference",
            Space::Volume => "volume",
        }
    }
}
