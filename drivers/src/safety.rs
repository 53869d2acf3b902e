//! The safety envelope: the force and speed caps, the workspace box and the largest robot-state age. The
//! controller checks every command against it and each robot driver checks again on its side; `SYSTEM.toml`'s
//! `[limits]` table is this type's serde.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::device::{RobotCommand, RobotState, Stamped};
use crate::settings::{InvalidSetting, positive};

/// An axis-aligned box in the robot base frame, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceBox {
    /// Minimum corner.
    pub min_mm: Point3<f64>,
    /// Maximum corner.
    pub max_mm: Point3<f64>,
}

impl WorkspaceBox {
    /// Whether `p` is inside (boundary included).
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min_mm[i] && p[i] <= self.max_mm[i])
    }
}

/// The safety envelope, enforced by the controller on every command and by each robot driver on its side.
/// The defaults are the patient-safe envelope of a sweep on a person (the controller's own caps); a robot
/// driver may hold a wider one of its own (the twin's arm does).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyLimits {
    /// Highest contact-force setpoint and highest measured force tolerated, N.
    pub max_force_n: f64,
    /// Highest Cartesian probe speed, mm/s.
    pub max_speed_mm_s: f64,
    /// Where the probe may go: the minimum corner of the workspace box, robot base frame, mm.
    pub workspace_min_mm: [f64; 3],
    /// The maximum corner, mm.
    pub workspace_max_mm: [f64; 3],
    /// A robot state older than this stops the sweep, s.
    pub max_state_age_s: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            max_force_n: 15.0,
            max_speed_mm_s: 50.0,
            workspace_min_mm: [200.0, -500.0, -50.0],
            workspace_max_mm: [1000.0, 500.0, 800.0],
            max_state_age_s: 0.1,
        }
    }
}

impl SafetyLimits {
    /// The envelope with `workspace` as its box.
    #[must_use]
    pub fn with_workspace(self, workspace: &WorkspaceBox) -> Self {
        Self {
            workspace_min_mm: workspace.min_mm.coords.into(),
            workspace_max_mm: workspace.max_mm.coords.into(),
            ..self
        }
    }

    /// Where the probe may go.
    pub fn workspace(&self) -> WorkspaceBox {
        WorkspaceBox {
            min_mm: Point3::from(self.workspace_min_mm),
            max_mm: Point3::from(self.workspace_max_mm),
        }
    }

    /// Checks every value; the key is relative to the envelope's table.
    pub fn validate(&self) -> Result<(), InvalidSetting> {
        positive("max_force_n", self.max_force_n)?;
        positive("max_speed_mm_s", self.max_speed_mm_s)?;
        positive("max_state_age_s", self.max_state_age_s)?;
        for i in 0..3 {
            let (lo, hi) = (self.workspace_min_mm[i], self.workspace_max_mm[i]);
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(InvalidSetting::new(
                    "workspace_max_mm",
                    format!("must exceed workspace_min_mm on every axis (axis {i}: {lo} .. {hi})"),
                ));
            }
        }
        Ok(())
    }
}

/// Which limit a command or a measurement broke.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyViolation {
    /// The force setpoint or the measured force is too high.
    #[error("force {force_n:.1} N over the {limit_n:.1} N cap")]
    Force {
        /// Requested or measured force, N.
        force_n: f64,
        /// The cap, N.
        limit_n: f64,
    },
    /// The requested speed is too high.
    #[error("speed {speed_mm_s:.1} mm/s over the {limit_mm_s:.1} mm/s cap")]
    Speed {
        /// Requested speed, mm/s.
        speed_mm_s: f64,
        /// The cap, mm/s.
        limit_mm_s: f64,
    },
    /// The target is outside the workspace box.
    #[error("target ({:.1}, {:.1}, {:.1}) mm is outside the workspace box", .target_mm.x, .target_mm.y, .target_mm.z)]
    Workspace {
        /// The offending target, base frame.
        target_mm: Point3<f64>,
    },
    /// The robot state is too old to act on.
    #[error("robot state is {age_s:.3} s old (limit {limit_s:.3} s)")]
    StaleState {
        /// Age of the newest state.
        age_s: f64,
        /// The limit.
        limit_s: f64,
    },
    /// A command with NaN/infinite numbers.
    #[error("command contains non-finite numbers")]
    NonFinite,
}

impl SafetyLimits {
    /// Checks a command against the envelope (force cap, speed cap, workspace, finite numbers).
    pub fn check_command(&self, command: &RobotCommand) -> Result<(), SafetyViolation> {
        let t = command.base_from_probe.translation.vector;
        let q = command.base_from_probe.rotation.coords;
        let finite = t.iter().chain(q.iter()).all(|v| v.is_finite())
            && command.max_speed_mm_s.is_finite()
            && command.contact_force_n.is_none_or(f64::is_finite);
        if !finite {
            return Err(SafetyViolation::NonFinite);
        }
        if let Some(force_n) = command.contact_force_n
            && force_n.abs() > self.max_force_n
        {
            return Err(SafetyViolation::Force {
                force_n,
                limit_n: self.max_force_n,
            });
        }
        if command.max_speed_mm_s > self.max_speed_mm_s {
            return Err(SafetyViolation::Speed {
                speed_mm_s: command.max_speed_mm_s,
                limit_mm_s: self.max_speed_mm_s,
            });
        }
        let target_mm = Point3::from(t);
        if !self.workspace().contains(&target_mm) {
            return Err(SafetyViolation::Workspace { target_mm });
        }
        Ok(())
    }

    /// Checks a measured state: its age at `now_s` and the measured contact force.
    pub fn check_state(&self, state: &Stamped<RobotState>, now_s: f64) -> Result<(), SafetyViolation> {
        let age_s = now_s - state.time_s;
        if age_s > self.max_state_age_s {
            return Err(SafetyViolation::StaleState {
                age_s,
                limit_s: self.max_state_age_s,
            });
        }
        let force_n = state.value.wrench.force_n.norm();
        if force_n > self.max_force_n {
            return Err(SafetyViolation::Force {
                force_n,
                limit_n: self.max_force_n,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::{ControlMode, Wrench};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    fn limits() -> SafetyLimits {
        SafetyLimits {
            max_force_n: 15.0,
            max_speed_mm_s: 50.0,
            workspace_min_mm: [200.0, -400.0, 0.0],
            workspace_max_mm: [900.0, 400.0, 700.0],
            max_state_age_s: 0.1,
        }
    }

    fn command_at(x: f64, force: Option<f64>, speed: f64) -> RobotCommand {
        RobotCommand {
            base_from_probe: Isometry3::from_parts(
                Translation3::new(x, 0.0, 200.0),
                UnitQuaternion::identity(),
            ),
            contact_force_n: force,
            max_speed_mm_s: speed,
        }
    }

    #[test]
    fn commands_outside_the_envelope_are_refused() {
        let l = limits();
        assert_eq!(l.check_command(&command_at(600.0, Some(5.0), 10.0)), Ok(()));
        assert!(matches!(
            l.check_command(&command_at(600.0, Some(20.0), 10.0)),
            Err(SafetyViolation::Force { .. })
        ));
        assert!(matches!(
            l.check_command(&command_at(600.0, None, 80.0)),
            Err(SafetyViolation::Speed { .. })
        ));
        assert!(matches!(
            l.check_command(&command_at(950.0, None, 10.0)),
            Err(SafetyViolation::Workspace { .. })
        ));
        assert_eq!(
            l.check_command(&command_at(f64::NAN, None, 10.0)),
            Err(SafetyViolation::NonFinite)
        );
    }

    #[test]
    fn stale_or_overloaded_states_are_flagged() {
        let l = limits();
        let state = RobotState {
            base_from_probe: Isometry3::identity(),
            wrench: Wrench {
                force_n: Vector3::new(0.0, 0.0, 5.0),
                torque_nm: Vector3::zeros(),
            },
            mode: ControlMode::DesiredForce,
            halted: false,
        };
        let fresh = Stamped::new(10.0, state.clone());
        assert_eq!(l.check_state(&fresh, 10.05), Ok(()));
        assert!(matches!(
            l.check_state(&fresh, 10.2),
            Err(SafetyViolation::StaleState { .. })
        ));
        let mut heavy = state;
        heavy.wrench.force_n.z = 16.0;
        assert!(matches!(
            l.check_state(&Stamped::new(10.0, heavy), 10.0),
            Err(SafetyViolation::Force { .. })
        ));
    }

    #[test]
    #[allow(clippy::float_cmp)] // the values are read as written
    fn the_envelope_reads_its_table_and_names_a_bad_key() {
        let read: SafetyLimits = toml::from_str("max_force_n = 12.0\nworkspace_min_mm = [0.0, -1.0, -2.0]\n")
            .expect("valid table");
        assert_eq!(read.max_force_n, 12.0);
        assert_eq!(read.workspace().min_mm, Point3::new(0.0, -1.0, -2.0));
        assert_eq!(read.max_speed_mm_s, SafetyLimits::default().max_speed_mm_s);
        assert!(toml::from_str::<SafetyLimits>("max_forse_n = 12.0\n").is_err());
        let flat = SafetyLimits {
            workspace_max_mm: [1000.0, 500.0, -50.0],
            ..SafetyLimits::default()
        };
        assert_eq!(flat.validate().expect_err("flat box").key, "workspace_max_mm");
        let weak = SafetyLimits {
            max_state_age_s: 0.0,
            ..SafetyLimits::default()
        };
        assert_eq!(weak.validate().expect_err("zero age").key, "max_state_age_s");
        assert_eq!(SafetyLimits::default().validate(), Ok(()));
    }
}
