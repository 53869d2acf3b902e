//! Scripted object motion: the ground truth `base_from_object(t)`.
//!
//! Motions run one after another. Motion `i` starts at the first world step at which the sweep
//! progress (see [`super::world`]) has reached its `at_progress` and motion `i - 1` has finished. Over
//! its `duration_s` it follows a quintic smoothstep `s(u) = 10u³ - 15u⁴ + 6u⁵` (zero velocity and
//! acceleration at both ends), and at fraction `s`
//!
//! ```text
//!   base_from_object(s) = T(s * translate) * base_from_object(before) * R_about(s * rotate)
//! ```
//!
//! where `R_about` turns about `rotate_axis` through `about`, both in the object frame, and `translate`
//! is in the base frame. Start times are recorded, so `base_from_object(t)` answers for any past `t`.

use nalgebra::Isometry3;

use super::scenario::ObjectMotion;

/// The smooth motion profile: 0 at `u <= 0`, 1 at `u >= 1`, zero slope and curvature at both ends.
pub fn smooth_profile(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}

/// The motions of a scenario and when each started.
#[derive(Debug, Clone, PartialEq)]
pub struct MotionTimeline {
    initial: Isometry3<f64>,
    motions: Vec<ObjectMotion>,
    started_s: Vec<Option<f64>>,
}

impl MotionTimeline {
    /// A timeline starting at `initial` (`base_from_object` before any motion).
    pub fn new(initial: Isometry3<f64>, motions: Vec<ObjectMotion>) -> Self {
        let started_s = vec![None; motions.len()];
        Self {
            initial,
            motions,
            started_s,
        }
    }

    /// The motions.
    pub fn motions(&self) -> &[ObjectMotion] {
        &self.motions
    }

    /// When each motion started (`None`: not yet).
    pub fn start_times_s(&self) -> &[Option<f64>] {
        &self.started_s
    }

    /// Starts the next motion at `now_s` if the progress has reached it and the previous one is over.
    /// Returns the index of a motion that started.
    pub fn trigger(&mut self, progress: f64, now_s: f64) -> Option<usize> {
        let next = self.started_s.iter().position(Option::is_none)?;
        if let Some(previous) = next.checked_sub(1) {
            let end = self.started_s[previous].map(|s| s + self.motions[previous].duration_s);
            if end.is_none_or(|end| now_s < end) {
                return None;
            }
        }
        (progress >= self.motions[next].at_progress).then(|| {
            self.started_s[next] = Some(now_s);
            next
        })
    }

    /// `base_from_object` at time `t_s` (motions that had not started by `t_s` count as not there).
    pub fn base_from_object(&self, t_s: f64) -> Isometry3<f64> {
        let mut pose = self.initial;
        for (motion, start) in self.motions.iter().zip(&self.started_s) {
            let Some(start) = start else { break };
            if t_s <= *start {
                break;
            }
            let s = smooth_profile((t_s - start) / motion.duration_s);
            pose = motion.apply(&pose, s);
        }
        pose
    }

    /// Whether some motion is under way at `t_s`.
    pub fn moving_at(&self, t_s: f64) -> bool {
        self.motions
            .iter()
            .zip(&self.started_s)
            .any(|(m, s)| s.is_some_and(|s| t_s > s && t_s < s + m.duration_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::float_cmp)] // the ends are exact by construction
    fn profile_is_smooth_and_ends_exactly() {
        assert_eq!(smooth_profile(0.0), 0.0);
        assert_eq!(smooth_profile(1.0), 1.0);
        assert_eq!(smooth_profile(-3.0), 0.0);
        assert_eq!(smooth_profile(4.0), 1.0);
        let h = 1e-6;
        let slope_at = |u: f64| (smooth_profile(u + h) - smooth_profile(u - h)) / (2.0 * h);
        assert!(slope_at(h).abs() < 1e-6 && slope_at(1.0 - h).abs() < 1e-6);
        assert!((slope_at(0.5) - 1.875).abs() < 1e-6);
    }
}
