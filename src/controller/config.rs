//! Settings of the sweep controller, with the defaults used on the digital twin and the real system. The
//! type is the `[controller]` table of both `SYSTEM.toml` and a scenario file: a setting added here (with
//! its doc and its default) is read, checked and written by both.

use marus_drivers::SafetyLimits;
use marus_drivers::settings::{InvalidSetting, positive};
use marus_pipeline::planning::PlanningParams;
use marus_pipeline::vision::VisionParams;
use serde::{Deserialize, Serialize};

/// How the sweep is executed, and the safety envelope every command is checked against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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
    /// No B-mode frame for this long while imaging (a stalled or cut stream) halts the sweep, so the
    /// volume gets no gap; it resumes before the last frame's place when frames arrive again, s.
    pub ultrasound_timeout_s: f64,
    /// Halted for want of B-mode frames this long (the source reconnecting) ends the sweep, s.
    pub ultrasound_abort_s: f64,
    /// A contact force out of its band while imaging holds the probe where it is (the path does not
    /// advance, so the volume gets no gap) while the arm's force control presses on; not back in the band
    /// within this, the probe is lifted and the contact approached again at the same place, s.
    pub contact_regain_s: f64,
    /// Camera frames tried for planning before giving up.
    pub planning_attempts: usize,
    /// Plan/monitor markers within this distance of a marker-source observation are the same marker, mm.
    pub marker_association_mm: f64,
    /// The safety envelope: a table of its own in the files (`SYSTEM.toml`'s `[limits]`), composed in by
    /// the file that holds both.
    #[serde(skip)]
    pub safety: SafetyLimits,
    /// Vision stages (markers, line, lift, normals); not in the files.
    #[serde(skip)]
    pub vision: VisionParams,
    /// Key points, orientations and pose resampling; not in the files.
    #[serde(skip)]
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
            ultrasound_timeout_s: 0.5,
            ultrasound_abort_s: 10.0,
            contact_regain_s: 2.0,
            planning_attempts: 5,
            marker_association_mm: 15.0,
            safety: SafetyLimits::default(),
            vision: VisionParams::default(),
            planning: PlanningParams::default(),
        }
    }
}

impl ControllerConfig {
    /// Checks every setting of the `[controller]` table, and that the sweep fits in its safety envelope
    /// (which [`SafetyLimits::validate`] checks on its own); keys are relative to the table.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        for (key, value) in [
            ("sweep_speed_mm_s", self.sweep_speed_mm_s),
            ("contact_force_n", self.contact_force_n),
            ("contact_band_n", self.contact_band_n),
            ("contact_settle_s", self.contact_settle_s),
            ("approach_height_mm", self.approach_height_mm),
            ("transit_speed_mm_s", self.transit_speed_mm_s),
            ("descent_speed_mm_s", self.descent_speed_mm_s),
            ("position_tolerance_mm", self.position_tolerance_mm),
            ("lead_mm", self.lead_mm),
            ("holdback_s", self.holdback_s),
            ("resume_overlap_mm", self.resume_overlap_mm),
            ("max_pose_extrapolation_s", self.max_pose_extrapolation_s),
            ("camera_timeout_s", self.camera_timeout_s),
            ("robot_stale_abort_s", self.robot_stale_abort_s),
            ("blind_abort_s", self.blind_abort_s),
            ("ultrasound_timeout_s", self.ultrasound_timeout_s),
            ("ultrasound_abort_s", self.ultrasound_abort_s),
            ("contact_regain_s", self.contact_regain_s),
            ("marker_association_mm", self.marker_association_mm),
        ] {
            positive(key, value)?;
        }
        if self.planning_attempts == 0 {
            return Err(InvalidSetting::new("planning_attempts", "must be at least 1"));
        }
        let limits = &self.safety;
        if self.contact_force_n > limits.max_force_n {
            return Err(InvalidSetting::new(
                "contact_force_n",
                format!(
                    "{} N is over the safety limit max_force_n = {} N",
                    self.contact_force_n, limits.max_force_n
                ),
            ));
        }
        for (key, speed) in [
            ("sweep_speed_mm_s", self.sweep_speed_mm_s),
            ("transit_speed_mm_s", self.transit_speed_mm_s),
            ("descent_speed_mm_s", self.descent_speed_mm_s),
        ] {
            if speed > limits.max_speed_mm_s {
                return Err(InvalidSetting::new(
                    key,
                    format!(
                        "{speed} mm/s is over the safety limit max_speed_mm_s = {} mm/s",
                        limits.max_speed_mm_s
                    ),
                ));
            }
        }
        Ok(())
    }
}
