//! What the camera sees of the robot: the probe, its holder and the forearm, as solids placed from the
//! probe's true pose. They hide parts of the line and markers in the camera images and in the marker
//! line-of-sight test.
//!
//! ```text
//!            forearm (cylinder, leaves the holder along `forearm_direction`, base frame)
//!           /
//!     [holder]   cylinder about the probe axis, on top of the housing
//!     [probe ]   box: x = thickness, y = the 37.5 mm array side, z = length (up from the face)
//!   ---- face ----  probe frame origin, z into the tissue
//! ```
//!
//! The forearm is a straight stand-in for the iiwa's wrist and forearm. The default leaves the
//! probe towards +y (across the block) and up, so it covers the block only near the probe.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use marus_pipeline::synthetic::{Occluder, SolidShape};

/// The sizes of the solids of the arm and probe.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmGeometry {
    /// Whether the arm and probe are drawn (and hide things) at all.
    pub enabled: bool,
    /// Half extents of the probe housing in the probe frame, mm (x thickness, y array side, z length).
    pub probe_half_extents_mm: Vector3<f64>,
    /// Radius of the holder (probe clamp, force sensor, flange), mm.
    pub holder_radius_mm: f64,
    /// Length of the holder along the probe axis, mm.
    pub holder_length_mm: f64,
    /// Radius of the forearm, mm.
    pub forearm_radius_mm: f64,
    /// Length of the forearm, mm.
    pub forearm_length_mm: f64,
    /// Direction the forearm leaves the holder in, base frame (normalised on use).
    pub forearm_direction: Vector3<f64>,
}

impl Default for ArmGeometry {
    fn default() -> Self {
        Self {
            enabled: true,
            probe_half_extents_mm: Vector3::new(9.0, 22.0, 45.0),
            holder_radius_mm: 30.0,
            holder_length_mm: 60.0,
            forearm_radius_mm: 35.0,
            forearm_length_mm: 350.0,
            forearm_direction: Vector3::new(0.0, 0.8, 0.6),
        }
    }
}

const PROBE_RGB: [u8; 3] = [55, 60, 75];
const ARM_RGB: [u8; 3] = [215, 215, 220];
/// Infrared albedo of the probe and arm relative to skin: matte, so that near the camera (the holder at
/// home is 250 mm from it) they stay well below the marker detector's threshold of 8x the background.
const ARM_IR_ALBEDO: f64 = 0.3;

/// A solid in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseSolid {
    /// Placement of the solid's frame in the base frame.
    pub base_from_solid: Isometry3<f64>,
    /// Its shape.
    pub shape: SolidShape,
    /// Colour.
    pub rgb: [u8; 3],
    /// Infrared albedo relative to skin.
    pub ir_albedo: f64,
}

impl BaseSolid {
    /// The renderer's occluder, placed in the object frame.
    pub fn in_object(&self, object_from_base: &Isometry3<f64>) -> Occluder {
        Occluder {
            object_from_solid: object_from_base * self.base_from_solid,
            shape: self.shape,
            rgb: self.rgb,
            ir_albedo: self.ir_albedo,
        }
    }
}

impl ArmGeometry {
    /// The solids for a probe at `base_from_probe` (empty when disabled).
    pub fn solids(&self, base_from_probe: &Isometry3<f64>) -> Vec<BaseSolid> {
        if !self.enabled {
            return Vec::new();
        }
        let half = self.probe_half_extents_mm;
        let probe = BaseSolid {
            base_from_solid: base_from_probe * Translation3::new(0.0, 0.0, -half.z),
            shape: SolidShape::Box {
                half_extents_mm: half,
            },
            rgb: PROBE_RGB,
            ir_albedo: ARM_IR_ALBEDO,
        };
        let holder_centre = -(2.0 * half.z + 0.5 * self.holder_length_mm);
        let holder = BaseSolid {
            base_from_solid: base_from_probe * Translation3::new(0.0, 0.0, holder_centre),
            shape: SolidShape::Cylinder {
                radius_mm: self.holder_radius_mm,
                half_length_mm: 0.5 * self.holder_length_mm,
            },
            rgb: ARM_RGB,
            ir_albedo: ARM_IR_ALBEDO,
        };
        let holder_top =
            base_from_probe * nalgebra::Point3::new(0.0, 0.0, -(2.0 * half.z + self.holder_length_mm));
        let direction = self
            .forearm_direction
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::z);
        let turn = UnitQuaternion::rotation_between(&Vector3::z(), &direction).unwrap_or_else(|| {
            // Pointing straight down: any half turn about a horizontal axis.
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let forearm_centre = holder_top + direction * (0.5 * self.forearm_length_mm);
        let forearm = BaseSolid {
            base_from_solid: Isometry3::from_parts(Translation3::from(forearm_centre.coords), turn),
            shape: SolidShape::Cylinder {
                radius_mm: self.forearm_radius_mm,
                half_length_mm: 0.5 * self.forearm_length_mm,
            },
            rgb: ARM_RGB,
            ir_albedo: ARM_IR_ALBEDO,
        };
        vec![probe, holder, forearm]
    }
}
