//! `[[fault]]`: device faults scripted into a twin sweep, each starting when the sweep's progress reaches
//! `at_progress` (as a motion does) and lasting `duration_s`. What each kind does to the twin's devices:
//!
//! | `kind`            | the twin                                                                   | extra keys            |
//! |-------------------|----------------------------------------------------------------------------|-----------------------|
//! | `robot_state_gap` | publishes no robot state (a stalled state topic)                           |                       |
//! | `camera_dropout`  | no camera frame and no marker set (the Kinect's stream stops)              |                       |
//! | `ultrasound_gap`  | acquires no B-mode frame (the stream stalls, the connection stays)         |                       |
//! | `ultrasound_cut`  | the stream's connection drops: frames of the window are lost, the source reports it disconnected once, then reconnects | |
//! | `marker_dropout`  | the listed markers are not seen (hidden, a reflection lost)                | `markers = [i, ...]`  |
//! | `spurious_marker` | one more marker blob is seen, on the skin at `position` (object frame)     | `position = [x, y]`   |
//! | `contact_lost`    | the measured force reads 0 N (the probe off the skin, or its sensor)       |                       |
//! | `force_spike`     | the measured force reads `force_n` along the probe axis                    | `force_n = 30.0`      |

use serde::{Deserialize, Serialize};

use super::{MAX_LIST_LEN, Scenario, ScenarioError};

/// The longest scripted fault, s (a cap on user data: a sweep's time limit is 900 s).
pub const MAX_FAULT_DURATION_S: f64 = 900.0;

/// What a scripted fault does (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultSpecKind {
    /// No robot state.
    RobotStateGap,
    /// No camera frame and no marker set.
    CameraDropout,
    /// No B-mode frame.
    UltrasoundGap,
    /// The ultrasound connection drops.
    UltrasoundCut,
    /// Some markers unseen.
    MarkerDropout,
    /// An extra marker blob.
    SpuriousMarker,
    /// The force reads zero.
    ContactLost,
    /// The force reads a spike.
    ForceSpike,
}

impl FaultSpecKind {
    /// The name in the scenario file.
    pub fn name(self) -> &'static str {
        match self {
            Self::RobotStateGap => "robot_state_gap",
            Self::CameraDropout => "camera_dropout",
            Self::UltrasoundGap => "ultrasound_gap",
            Self::UltrasoundCut => "ultrasound_cut",
            Self::MarkerDropout => "marker_dropout",
            Self::SpuriousMarker => "spurious_marker",
            Self::ContactLost => "contact_lost",
            Self::ForceSpike => "force_spike",
        }
    }
}

/// `[[fault]]`: one scripted device fault.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSpec {
    /// What it does.
    pub kind: FaultSpecKind,
    /// When it starts: the fraction of the planned path swept so far.
    pub at_progress: f64,
    /// How long it lasts, s.
    pub duration_s: f64,
    /// `marker_dropout`: the indices of the unseen markers in `[markers] points_xy`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<usize>,
    /// `spurious_marker`: where the extra blob is, on the phantom's top (object frame x, y), mm.
    #[serde(default, rename = "position", skip_serializing_if = "Option::is_none")]
    pub position_xy_mm: Option<[f64; 2]>,
    /// `force_spike`: the force the sensor reads along the probe axis, N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force_n: Option<f64>,
}

impl Scenario {
    /// Checks `[[fault]]`: the trigger and duration of each, and that each has exactly the keys of its kind.
    pub(super) fn validate_faults(&self) -> Result<(), ScenarioError> {
        if self.faults.len() > MAX_LIST_LEN {
            return Err(ScenarioError::invalid(
                "fault",
                format!("{} entries, at most {MAX_LIST_LEN}", self.faults.len()),
            ));
        }
        for (i, fault) in self.faults.iter().enumerate() {
            let key = |name: &str| format!("fault[{i}].{name}");
            if !(0.0..=1.0).contains(&fault.at_progress) {
                return Err(ScenarioError::invalid(
                    key("at_progress"),
                    format!(
                        "must be a fraction of the path in [0, 1], got {}",
                        fault.at_progress
                    ),
                ));
            }
            if !(fault.duration_s > 0.0 && fault.duration_s <= MAX_FAULT_DURATION_S) {
                return Err(ScenarioError::invalid(
                    key("duration_s"),
                    format!(
                        "must be positive and at most {MAX_FAULT_DURATION_S} s, got {}",
                        fault.duration_s
                    ),
                ));
            }
            let kind = fault.kind;
            let wants = |extra: FaultSpecKind| kind == extra;
            let unexpected = [
                ("markers", !fault.markers.is_empty(), FaultSpecKind::MarkerDropout),
                (
                    "position",
                    fault.position_xy_mm.is_some(),
                    FaultSpecKind::SpuriousMarker,
                ),
                ("force_n", fault.force_n.is_some(), FaultSpecKind::ForceSpike),
            ];
            for (name, given, owner) in unexpected {
                if given && !wants(owner) {
                    return Err(ScenarioError::invalid(
                        key(name),
                        format!("is a key of `{}` faults, not of `{}`", owner.name(), kind.name()),
                    ));
                }
                if !given && wants(owner) {
                    return Err(ScenarioError::invalid(
                        key(name),
                        format!("a `{}` fault needs it", kind.name()),
                    ));
                }
            }
            let markers = self.markers.points_xy_mm.len();
            if fault.markers.len() > MAX_LIST_LEN {
                return Err(ScenarioError::invalid(key("markers"), "too many entries"));
            }
            if let Some(m) = fault.markers.iter().find(|m| **m >= markers) {
                return Err(ScenarioError::invalid(
                    key("markers"),
                    format!(
                        "marker {m} does not exist: the scenario has {markers} markers (0 to {})",
                        markers.saturating_sub(1)
                    ),
                ));
            }
            if let Some(p) = fault.position_xy_mm
                && !p.iter().all(|v| v.is_finite())
            {
                return Err(ScenarioError::invalid(key("position"), "must be finite"));
            }
            if let Some(f) = fault.force_n
                && !(f.is_finite() && (0.0..=1000.0).contains(&f))
            {
                return Err(ScenarioError::invalid(
                    key("force_n"),
                    format!("must be between 0 and 1000 N, got {f}"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::Scenario;

    fn error_of(faults: &str) -> String {
        Scenario::from_toml_str(faults)
            .expect_err("the fault is refused")
            .to_string()
    }

    #[test]
    fn every_kind_parses_with_its_own_keys_and_round_trips() {
        let text = r#"
[[fault]]
kind = "robot_state_gap"
at_progress = 0.1
duration_s = 0.4
[[fault]]
kind = "marker_dropout"
at_progress = 0.2
duration_s = 1.0
markers = [2, 3]
[[fault]]
kind = "spurious_marker"
at_progress = 0.3
duration_s = 1.0
position = [10.0, 25.0]
[[fault]]
kind = "force_spike"
at_progress = 0.5
duration_s = 0.05
force_n = 30.0
"#;
        let scenario = Scenario::from_toml_str(text).expect("valid faults");
        assert_eq!(scenario.faults.len(), 4);
        assert_eq!(scenario.faults[1].markers, vec![2, 3]);
        assert_eq!(scenario.faults[2].position_xy_mm, Some([10.0, 25.0]));
        assert_eq!(scenario.faults[3].force_n, Some(30.0));
        let again = Scenario::from_toml_str(&scenario.to_toml_string()).expect("written faults parse");
        assert_eq!(again, scenario);
    }

    #[test]
    fn a_fault_with_a_key_of_another_kind_or_without_its_own_is_refused_naming_the_key() {
        let e = error_of(
            "[[fault]]\nkind = \"contact_lost\"\nat_progress = 0.5\nduration_s = 1.0\nforce_n = 3.0\n",
        );
        assert!(
            e.contains("`fault[0].force_n`") && e.contains("`force_spike`"),
            "{e}"
        );
        let e = error_of("[[fault]]\nkind = \"marker_dropout\"\nat_progress = 0.5\nduration_s = 1.0\n");
        assert!(e.contains("`fault[0].markers`") && e.contains("needs it"), "{e}");
        let e = error_of(
            "[[fault]]\nkind = \"marker_dropout\"\nat_progress = 0.5\nduration_s = 1.0\nmarkers = [7]\n",
        );
        assert!(
            e.contains("marker 7 does not exist: the scenario has 5 markers"),
            "{e}"
        );
        let e = error_of("[[fault]]\nkind = \"camera_dropout\"\nat_progress = 1.5\nduration_s = 1.0\n");
        assert!(e.contains("`fault[0].at_progress`"), "{e}");
        let e = error_of("[[fault]]\nkind = \"camera_dropout\"\nat_progress = 0.5\nduration_s = 1e9\n");
        assert!(
            e.contains("`fault[0].duration_s`") && e.contains("at most 900 s"),
            "{e}"
        );
        let e = error_of("[[fault]]\nkind = \"solar_flare\"\nat_progress = 0.5\nduration_s = 1.0\n");
        assert!(e.contains("solar_flare") && e.contains("robot_state_gap"), "{e}");
    }
}
