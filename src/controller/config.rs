//! Settings of the sweep controller, with the defaults used on the digital twin and the real system.

use marus_drivers::{SafetyLimits, WorkspaceBox};
use marus_pipeline::planning::PlanningParams;
use marus_pipeline::vision::VisionParams;
use nalgebra::Point3;

/// How the sweep is executed, and the safety envelope every command is checked against.
#[derive(Debug, Clone, PartialEq)]
pub struct ControllerConfig {
    /// Probe speed along the path while imaging, mm/s (the paper sweeps at about 10 mm/s).
    pub sweep_speed_mm_s: f64,
    /// Contact force held along the probe axis while imaging, N.
    pub contact_force_n: f64,
    /// A frame is compounded only while the measured contact force is within this of the setpoint, N.
    pub contact_band_n: f64,
    /// The force must stay in the band this long after touch-down before the sweep starts, s.
    pub contact_settle_s: f64,
    /// Height above the surface (along the probe axis) of the approach and retract poses, mm.
    pub approach_height_mm: f64,
    /// Speed of free-space moves (approach, retract), mm/s.
    pub transit_speed_mm_s: f64,
    /// Speed while descending onto the surface in force mode, mm/s.
    pub descent_speed_mm_s: f64,
    /// A free-space move is complete when the probe is this close to its target, mm.
    pub position_tolerance_mm: f64,
    /// How far the commanded point may run ahead of the probe's measured progress, mm.
    pub lead_mm: f64,
    /// Ultrasound frames wait this long before being compounded, so frames taken between the start of
    /// an object motion and its detection can still be withheld, s.
    pub holdback_s: f64,
    /// After a re-registration the sweep resumes this far before the breakpoint, so the parts overlap, mm.
    pub resume_overlap_mm: f64,
    /// A frame is placed only when a robot state lies within this of its acquisition time, s.
    pub max_pose_extrapolation_s: f64,
    /// With no marker observation for this long, the camera counts as lost (the monitor is told), s.
    pub camera_timeout_s: f64,
    /// A stale robot state stops the sweep; if it stays stale this long, the sweep is aborted, s.
    pub robot_stale_abort_s: f64,
    /// Markers lost (or the camera silent) for this long ends the sweep, s.
    pub blind_abort_s: f64,
    /// Camera frames tried for planning before giving up.
    pub planning_attempts: usize,
    /// Plan/monitor markers within this distance of a marker-source observation are the same marker, mm.
    pub marker_association_mm: f64,
    /// The safety envelope.
    pub safety: SafetyLimits,
    /// Vision stages (markers, line, lift, normals).
    pub vision: VisionParams,
    /// Key points, orientations and pose resampling.
    pub planning: PlanningParams,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            sweep_speed_mm_s: 10.0,
            contact_force_n: 5.0,
            contact_band_n: 2.0,
            contact_settle_s: 0.3,
            approach_height_mm: 30.0,
            transit_speed_mm_s: 40.0,
            descent_speed_mm_s: 8.0,
            position_tolerance_mm: 1.5,
            lead_mm: 3.0,
            holdback_s: 1.0,
            resume_overlap_mm: 3.0,
            max_pose_extrapolation_s: 0.02,
            camera_timeout_s: 0.2,
            robot_stale_abort_s: 2.0,
            blind_abort_s: 60.0,
            planning_attempts: 5,
            marker_association_mm: 15.0,
            safety: SafetyLimits {
                max_force_n: 15.0,
                max_speed_mm_s: 50.0,
                workspace: WorkspaceBox {
                    min_mm: Point3::new(200.0, -500.0, -50.0),
                    max_mm: Point3::new(1000.0, 500.0, 800.0),
                },
                max_state_age_s: 0.1,
            },
            vision: VisionParams::default(),
            planning: PlanningParams::default(),
        }
    }
}
