//! The scenario file of the digital twin (the TOML schema the README documents): the phantom, the drawn line,
//! the markers, where the object and the camera are, the sweep settings, scripted object motions and
//! the sensor noise.
//!
//! Units: the file speaks millimetres, seconds and degrees; the fields carry their unit in their name
//! (`size_mm`, `rpy_deg`) and are renamed to the file's keys (`size`, `rpy`). Everything the twin
//! computes goes through the methods here, which return radians and `nalgebra` isometries.
//!
//! Frames (all right-handed, mm):
//! ```text
//!   object: x along the block, y across, z up; origin at the centre of the top surface.
//!           flat top (top_radius = 0): the top is z = 0, the block spans z in [-height, 0];
//!           top_radius = R > 0: the top is the cylinder of radius R about the line (y = 0, z = -R),
//!           parallel to x, highest (z = 0) along y = 0.
//!   base:   the robot base; base_from_object = [object] position, rpy (initial pose)
//!   camera: colour optical frame (x right, y down, z ahead); base_from_camera = [camera] position, rpy
//!   rpy = [roll, pitch, yaw] in degrees, fixed axes:  R = Rz(yaw) * Ry(pitch) * Rx(roll)
//!           (the ROS / URDF convention; nalgebra's Rotation3::from_euler_angles(roll, pitch, yaw)).
//!   The default camera rpy = (180, 0, 90): camera z = -base z (looking down), camera x = base y,
//!   camera y = base x, so the block's length runs down the image.
//! ```
//!
//! Every key has a default: the values of the README's example, except `[[motion]]` (none by default).
//! Unknown keys are errors that name the key. [`Scenario::validate`] rejects impossible scenes with
//! the field and the problem: negative or non-finite numbers, a line or markers off the top surface,
//! vessels outside the block, a camera that does not see the line and markers, motions that carry the
//! top surface (line and markers) out of the robot's workspace (checked at the start and at the end of
//! every motion).

mod faults;
mod validate;

pub use faults::{FaultSpec, FaultSpecKind, MAX_FAULT_DURATION_S};

use std::path::Path;

use nalgebra::{Isometry3, Point2, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::device::WorkspaceBox;
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::synthetic::{MARKER_DIAMETER_MM, Phantom};

/// Why a scenario could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{path}: cannot read the scenario: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid TOML, a wrong type, or an unknown key (the message names it and its line).
    #[error("{origin}: {message}")]
    Parse {
        /// The file, or `scenario` for a string.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// The scene is impossible.
    #[error("{origin}: `{field}`: {problem}")]
    Invalid {
        /// The file, or `scenario` for a string.
        origin: String,
        /// The offending key, e.g. `line.points_xy[3]`.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
}

impl ScenarioError {
    fn invalid(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::Invalid {
            origin: "scenario".into(),
            field: field.into(),
            problem: problem.into(),
        }
    }

    fn with_origin(self, path: &Path) -> Self {
        let origin = path.display().to_string();
        match self {
            Self::Parse { message, .. } => Self::Parse { origin, message },
            Self::Invalid { field, problem, .. } => Self::Invalid {
                origin,
                field,
                problem,
            },
            read @ Self::Read { .. } => read,
        }
    }
}

/// A whole scenario file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// `[phantom]`.
    pub phantom: PhantomSpec,
    /// `[line]`.
    pub line: LineSpec,
    /// `[markers]`.
    pub markers: MarkersSpec,
    /// `[object]`: the initial pose of the object frame in the robot base frame.
    pub object: PoseSpec,
    /// `[camera]`.
    pub camera: CameraSpec,
    /// `[sweep]`.
    pub sweep: SweepSpec,
    /// `[[motion]]`, in the order they happen.
    #[serde(rename = "motion", skip_serializing_if = "Vec::is_empty")]
    pub motions: Vec<MotionSpec>,
    /// `[noise]`.
    pub noise: NoiseSpec,
    /// `[[fault]]`: scripted device faults (see [`FaultSpec`]).
    #[serde(rename = "fault", skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultSpec>,
    /// `[controller]`: the sweep controller's settings for this scenario, the keys of `SYSTEM.toml`'s
    /// `[controller]` (the sweep's speed and force are `[sweep]`'s). The twin session owns their type and
    /// checks them (`marus::session::twin`); the world model keeps the table as written, so it does not
    /// depend on the controller.
    #[serde(skip_serializing_if = "toml::Table::is_empty")]
    pub controller: toml::Table,
}

/// `[phantom]`: the gel block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhantomSpec {
    /// Length (x), width (y), height (z), mm.
    #[serde(rename = "size")]
    pub size_mm: [f64; 3],
    /// 0 = flat top, else a cylindrical top of this radius about x, mm (at least width / 2).
    #[serde(rename = "top_radius")]
    pub top_radius_mm: f64,
    /// Seed of the object-fixed speckle field.
    pub speckle_seed: u64,
    /// `[[phantom.vessels]]`: anechoic tubes.
    pub vessels: Vec<VesselSpec>,
}

/// `[[phantom.vessels]]`: an anechoic tube along a polyline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VesselSpec {
    /// Centre line, object frame, mm.
    #[serde(rename = "centerline")]
    pub centerline_mm: Vec<[f64; 3]>,
    /// Lumen radius, mm.
    #[serde(rename = "radius")]
    pub radius_mm: f64,
}

/// `[line]`: the red line drawn on the top surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LineSpec {
    /// The stroke's centre line in the object's xy plane (projected onto the top), mm.
    #[serde(rename = "points_xy")]
    pub points_xy_mm: Vec<[f64; 2]>,
    /// Narrowest and widest stroke, mm.
    #[serde(rename = "width")]
    pub width_mm: [f64; 2],
}

/// `[markers]`: passive 11.5 mm spheres resting on the top surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkersSpec {
    /// Where each sphere touches the top, object xy, mm. The first two are the line's end markers.
    #[serde(rename = "points_xy")]
    pub points_xy_mm: Vec<[f64; 2]>,
}

/// A pose in the robot base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseSpec {
    /// Translation, mm.
    #[serde(rename = "position")]
    pub position_mm: [f64; 3],
    /// Roll, pitch, yaw in degrees: `R = Rz(yaw) * Ry(pitch) * Rx(roll)`.
    #[serde(rename = "rpy")]
    pub rpy_deg: [f64; 3],
}

/// `[camera]`: the camera pose in the base frame and its intrinsics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Translation, mm.
    #[serde(rename = "position")]
    pub position_mm: [f64; 3],
    /// Roll, pitch, yaw in degrees (see the module documentation).
    #[serde(rename = "rpy")]
    pub rpy_deg: [f64; 3],
    /// Pinhole intrinsics of the colour camera.
    pub intrinsics: IntrinsicsSpec,
}

/// `[camera] intrinsics = { width, height, fx, fy, cx, cy }` (pixels; no distortion).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IntrinsicsSpec {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

/// `[sweep]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SweepSpec {
    /// Probe speed along the path, mm/s.
    #[serde(rename = "speed")]
    pub speed_mm_s: f64,
    /// Contact-force setpoint, N.
    #[serde(rename = "force")]
    pub force_n: f64,
    /// Depth of the B-mode image, mm.
    #[serde(rename = "image_depth")]
    pub image_depth_mm: f64,
}

/// `[[motion]]`: one scripted object motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionSpec {
    /// When it starts: the fraction of the planned path swept so far (see `sim::world`).
    pub at_progress: f64,
    /// Translation in the base frame, mm.
    #[serde(rename = "translate")]
    pub translate_mm: [f64; 3],
    /// Rotation axis, object frame (need not be unit length).
    pub rotate_axis: [f64; 3],
    /// Rotation angle, degrees.
    pub rotate_deg: f64,
    /// Rotation centre, object frame, mm.
    #[serde(rename = "about")]
    pub about_mm: [f64; 3],
    /// How long the motion takes, s.
    pub duration_s: f64,
}

/// `[noise]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseSpec {
    /// Standard deviation of the depth noise, mm.
    #[serde(rename = "depth_sd")]
    pub depth_sd_mm: f64,
    /// Standard deviation of the marker positions across / along the camera's optical axis, mm.
    #[serde(rename = "marker_sd")]
    pub marker_sd_mm: [f64; 2],
    /// Seed of every sensor-noise stream.
    pub seed: u64,
}

impl Default for PhantomSpec {
    fn default() -> Self {
        Self {
            size_mm: [320.0, 110.0, 70.0],
            top_radius_mm: 0.0,
            speckle_seed: 3,
            vessels: vec![VesselSpec::default()],
        }
    }
}

impl Default for VesselSpec {
    fn default() -> Self {
        Self {
            centerline_mm: vec![[-150.0, -5.0, -25.0], [0.0, 5.0, -30.0], [150.0, 0.0, -22.0]],
            radius_mm: 3.0,
        }
    }
}

impl Default for LineSpec {
    fn default() -> Self {
        Self {
            points_xy_mm: vec![
                [-140.0, -5.0],
                [-70.0, 8.0],
                [0.0, 0.0],
                [70.0, -8.0],
                [140.0, 4.0],
            ],
            width_mm: [3.0, 6.0],
        }
    }
}

impl Default for MarkersSpec {
    fn default() -> Self {
        Self {
            points_xy_mm: vec![
                [-155.0, -5.0],
                [155.0, 4.0],
                [-60.0, 40.0],
                [30.0, -42.0],
                [100.0, 38.0],
            ],
        }
    }
}

impl Default for PoseSpec {
    fn default() -> Self {
        Self {
            position_mm: [600.0, 0.0, 150.0],
            rpy_deg: [0.0, 0.0, 0.0],
        }
    }
}

impl Default for CameraSpec {
    fn default() -> Self {
        Self {
            position_mm: [600.0, 0.0, 800.0],
            rpy_deg: [180.0, 0.0, 90.0],
            intrinsics: IntrinsicsSpec::default(),
        }
    }
}

impl Default for IntrinsicsSpec {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            fx: 612.0,
            fy: 612.0,
            cx: 639.5,
            cy: 359.5,
        }
    }
}

impl Default for SweepSpec {
    fn default() -> Self {
        Self {
            speed_mm_s: 10.0,
            force_n: 5.0,
            image_depth_mm: 50.0,
        }
    }
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self {
            at_progress: 0.4,
            translate_mm: [0.0, 0.0, 0.0],
            rotate_axis: [0.0, 0.0, 1.0],
            rotate_deg: 0.0,
            about_mm: [0.0, 0.0, 0.0],
            duration_s: 2.0,
        }
    }
}

impl Default for NoiseSpec {
    fn default() -> Self {
        Self {
            depth_sd_mm: 1.0,
            marker_sd_mm: [0.7, 1.5],
            seed: 7,
        }
    }
}

/// The rotation of an `rpy = [roll, pitch, yaw]` in degrees: `Rz(yaw) * Ry(pitch) * Rx(roll)`.
pub fn rotation_from_rpy_deg(rpy_deg: [f64; 3]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(
        rpy_deg[0].to_radians(),
        rpy_deg[1].to_radians(),
        rpy_deg[2].to_radians(),
    )
}

/// The isometry of a position (mm) and an rpy (degrees).
pub fn isometry_from_spec(position_mm: [f64; 3], rpy_deg: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(position_mm[0], position_mm[1], position_mm[2]),
        rotation_from_rpy_deg(rpy_deg),
    )
}

/// One motion in internal units.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectMotion {
    /// Start trigger: fraction of the planned path.
    pub at_progress: f64,
    /// Translation in the base frame, mm.
    pub translate_mm: Vector3<f64>,
    /// Rotation axis in the object frame (unit).
    pub rotate_axis: Unit<Vector3<f64>>,
    /// Rotation angle, radians.
    pub rotate_rad: f64,
    /// Rotation centre in the object frame, mm.
    pub about_mm: Point3<f64>,
    /// Duration, s.
    pub duration_s: f64,
}

impl ObjectMotion {
    /// The pose change at motion fraction `s` in [0, 1]: `base_from_object(s) = T(s t) * before * R_about(s a)`.
    pub fn apply(&self, base_from_object_before: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
        let rotation = UnitQuaternion::from_axis_angle(&self.rotate_axis, s * self.rotate_rad);
        // Rotation about `about` in the object frame: p -> about + R (p - about).
        let about = self.about_mm.coords;
        let object_rotation = Isometry3::from_parts(Translation3::from(about - rotation * about), rotation);
        Translation3::from(self.translate_mm * s) * base_from_object_before * object_rotation
    }
}

/// The workspace the default digital-twin robot reaches (base frame), used by [`Scenario::validate`].
pub fn default_workspace() -> WorkspaceBox {
    WorkspaceBox {
        min_mm: Point3::new(150.0, -600.0, 0.0),
        max_mm: Point3::new(1100.0, 600.0, 900.0),
    }
}

/// The highest contact force and probe speed the digital-twin robot accepts.
pub const SIM_MAX_FORCE_N: f64 = 25.0;
/// See [`SIM_MAX_FORCE_N`].
pub const SIM_MAX_SPEED_MM_S: f64 = 150.0;
/// The deepest B-mode image the simulated probe makes, mm.
pub const MAX_IMAGE_DEPTH_MM: f64 = 250.0;
/// At most this many vessels, vessel points, line points, markers and motions (a cap on user data).
pub const MAX_LIST_LEN: usize = 4096;

/// `[controller]` may nest tables and arrays at most this deep (its settings are one or two levels).
pub const MAX_CONTROLLER_DEPTH: usize = 4;

impl Scenario {
    /// Parses and validates a scenario from TOML text (against [`default_workspace`]).
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let scenario: Self = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: "scenario".into(),
            message: e.to_string(),
        })?;
        scenario.validate(&default_workspace())?;
        Ok(scenario)
    }

    /// Reads, parses and validates a scenario file; errors name the file.
    pub fn from_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text).map_err(|e| e.with_origin(path))
    }

    /// The scenario as TOML (every key written).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a scenario is plain numbers and arrays")
    }

    /// The built-in demo (`marus demo`): the default phantom with a curved top and one large motion
    /// (a 60 mm sideways shift with a 15 degree turn, at 45 % of the path). Its three extra markers sit
    /// near the -y edge, away from the arm (which leaves the probe towards +y) and out of the holder's
    /// shadow, so during a sweep along the line at most one marker is hidden at a time (an end marker,
    /// within about 55 mm of its end of the line; `tests/sim_markers.rs` measures this).
    pub fn builtin_demo() -> Self {
        Self {
            phantom: PhantomSpec {
                size_mm: [320.0, 110.0, 70.0],
                top_radius_mm: 120.0,
                speckle_seed: 3,
                vessels: vec![VesselSpec::default()],
            },
            markers: MarkersSpec {
                points_xy_mm: vec![
                    [-155.0, -5.0],
                    [155.0, 4.0],
                    [-80.0, -47.0],
                    [10.0, -48.0],
                    [95.0, -47.0],
                ],
            },
            motions: vec![MotionSpec {
                at_progress: 0.45,
                translate_mm: [0.0, 60.0, 0.0],
                rotate_axis: [0.0, 0.0, 1.0],
                rotate_deg: 15.0,
                about_mm: [0.0, 0.0, 0.0],
                duration_s: 2.0,
            }],
            ..Self::default()
        }
    }

    /// The phantom block as the renderer sees it.
    pub fn phantom_shape(&self) -> Phantom {
        Phantom {
            size_mm: self.phantom.size_mm,
            top_radius_mm: (self.phantom.top_radius_mm > 0.0).then_some(self.phantom.top_radius_mm),
        }
    }

    /// `base_from_object` before any motion.
    pub fn base_from_object_initial(&self) -> Isometry3<f64> {
        isometry_from_spec(self.object.position_mm, self.object.rpy_deg)
    }

    /// `base_from_camera`.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        isometry_from_spec(self.camera.position_mm, self.camera.rpy_deg)
    }

    /// The camera's intrinsics (a distortion-free pinhole).
    pub fn intrinsics(&self) -> CameraIntrinsics {
        let i = &self.camera.intrinsics;
        CameraIntrinsics::pinhole(i.width, i.height, i.fx, i.fy, i.cx, i.cy)
    }

    /// The line's xy points.
    pub fn line_points_xy(&self) -> Vec<Point2<f64>> {
        self.line
            .points_xy_mm
            .iter()
            .map(|p| Point2::new(p[0], p[1]))
            .collect()
    }

    /// Where each marker sphere touches the top, object xy.
    pub fn marker_points_xy(&self) -> Vec<Point2<f64>> {
        self.markers
            .points_xy_mm
            .iter()
            .map(|p| Point2::new(p[0], p[1]))
            .collect()
    }

    /// Marker sphere centres in the object frame (resting on the top, one radius along the normal).
    pub fn marker_centres_object(&self) -> Vec<Point3<f64>> {
        let phantom = self.phantom_shape();
        self.marker_points_xy()
            .into_iter()
            .map(|xy| {
                phantom.top_point(xy) + phantom.top_normal(xy).into_inner() * (0.5 * MARKER_DIAMETER_MM)
            })
            .collect()
    }

    /// The motions in internal units (radians, unit axes). Call after [`Scenario::validate`].
    pub fn object_motions(&self) -> Vec<ObjectMotion> {
        self.motions
            .iter()
            .map(|m| ObjectMotion {
                at_progress: m.at_progress,
                translate_mm: Vector3::from(m.translate_mm),
                rotate_axis: Unit::try_new(Vector3::from(m.rotate_axis), 1e-12)
                    .unwrap_or_else(Vector3::z_axis),
                rotate_rad: m.rotate_deg.to_radians(),
                about_mm: Point3::from(m.about_mm),
                duration_s: m.duration_s,
            })
            .collect()
    }

    /// `base_from_object` after each motion has completed (one entry per motion).
    pub fn poses_after_motions(&self) -> Vec<Isometry3<f64>> {
        let mut pose = self.base_from_object_initial();
        self.object_motions()
            .iter()
            .map(|m| {
                pose = m.apply(&pose, 1.0);
                pose
            })
            .collect()
    }
}
