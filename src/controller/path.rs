//! The planned sweep as a path the robot follows: probe poses in the robot base frame, parameterised by
//! arc length, with interpolation between poses and progress measurement of the actual probe position.
//!
//! ```text
//!   base_from_probe(s), s in [0, length_mm]   (translation: linear, rotation: slerp between planned poses)
//! ```

use nalgebra::{Isometry3, Point3, Translation3};

/// Why a path cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    /// Fewer than two poses.
    #[error("a sweep path needs at least two poses, got {0}")]
    TooFewPoses(usize),
    /// Arc lengths must increase strictly and match the poses.
    #[error("arc lengths must increase strictly, one per pose (pose {index})")]
    BadArcs {
        /// First offending pose.
        index: usize,
    },
    /// A pose or arc length is NaN or infinite.
    #[error("pose {index} is not finite")]
    NonFinite {
        /// Offending pose.
        index: usize,
    },
}

/// Probe poses along the sweep, in the robot base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepPath {
    poses: Vec<Isometry3<f64>>,
    arcs_mm: Vec<f64>,
}

impl SweepPath {
    /// Builds a path from `base_from_probe` poses and their arc lengths along the drawn line.
    pub fn new(poses: Vec<Isometry3<f64>>, arcs_mm: Vec<f64>) -> Result<Self, PathError> {
        if poses.len() < 2 {
            return Err(PathError::TooFewPoses(poses.len()));
        }
        if arcs_mm.len() != poses.len() {
            return Err(PathError::BadArcs {
                index: arcs_mm.len().min(poses.len()),
            });
        }
        for (index, (pose, arc)) in poses.iter().zip(&arcs_mm).enumerate() {
            let finite = pose
                .translation
                .vector
                .iter()
                .chain(pose.rotation.coords.iter())
                .all(|v| v.is_finite())
                && arc.is_finite();
            if !finite {
                return Err(PathError::NonFinite { index });
            }
            if index > 0 && *arc <= arcs_mm[index - 1] {
                return Err(PathError::BadArcs { index });
            }
        }
        Ok(Self { poses, arcs_mm })
    }

    /// Arc length of the first pose, mm.
    pub fn start_mm(&self) -> f64 {
        self.arcs_mm[0]
    }

    /// Arc length of the last pose, mm.
    pub fn end_mm(&self) -> f64 {
        self.arcs_mm[self.arcs_mm.len() - 1]
    }

    /// The planned poses.
    pub fn poses(&self) -> &[Isometry3<f64>] {
        &self.poses
    }

    /// Their arc lengths, mm.
    pub fn arcs_mm(&self) -> &[f64] {
        &self.arcs_mm
    }

    /// The pose at arc length `s_mm` (clamped to the path).
    pub fn pose_at(&self, s_mm: f64) -> Isometry3<f64> {
        let s = s_mm.clamp(self.start_mm(), self.end_mm());
        let i = self
            .arcs_mm
            .partition_point(|&a| a <= s)
            .clamp(1, self.poses.len() - 1);
        let (a0, a1) = (self.arcs_mm[i - 1], self.arcs_mm[i]);
        let t = (s - a0) / (a1 - a0);
        let (p0, p1) = (&self.poses[i - 1], &self.poses[i]);
        let translation = p0.translation.vector.lerp(&p1.translation.vector, t);
        let rotation = p0.rotation.slerp(&p1.rotation, t);
        Isometry3::from_parts(Translation3::from(translation), rotation)
    }

    /// The arc length whose pose is nearest to `p_in_base`, searched in `[from_mm, to_mm]`. Used to measure
    /// how far along the path the real probe is (the lateral error is reported separately).
    pub fn nearest_arc_mm(&self, p_in_base: &Point3<f64>, from_mm: f64, to_mm: f64) -> f64 {
        let (lo, hi) = (from_mm.max(self.start_mm()), to_mm.min(self.end_mm()));
        if hi <= lo {
            return lo.min(self.end_mm());
        }
        let mut best = (f64::INFINITY, lo);
        let first = self.arcs_mm.partition_point(|&a| a < lo).saturating_sub(1);
        for i in first..self.poses.len() - 1 {
            if self.arcs_mm[i] > hi {
                break;
            }
            let a = Point3::from(self.poses[i].translation.vector);
            let b = Point3::from(self.poses[i + 1].translation.vector);
            let ab = b - a;
            let t = if ab.norm_squared() > 0.0 {
                ((p_in_base - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let s = (self.arcs_mm[i] + t * (self.arcs_mm[i + 1] - self.arcs_mm[i])).clamp(lo, hi);
            let d = (self.pose_at(s).translation.vector - p_in_base.coords).norm();
            if d < best.0 {
                best = (d, s);
            }
        }
        best.1
    }

    /// The same path with every pose moved by `after_from_before` (base frame): the object moved, so the
    /// line drawn on it did too.
    #[must_use]
    pub fn transformed(&self, after_from_before: &Isometry3<f64>) -> Self {
        Self {
            poses: self.poses.iter().map(|p| after_from_before * p).collect(),
            arcs_mm: self.arcs_mm.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn straight_path() -> SweepPath {
        let poses = (0..=10)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(f64::from(i) * 10.0, 0.0, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), f64::from(i) * 0.05),
                )
            })
            .collect();
        SweepPath::new(poses, (0..=10).map(|i| f64::from(i) * 10.0).collect()).unwrap()
    }

    #[test]
    fn interpolates_position_and_rotation_between_poses() {
        let path = straight_path();
        let mid = path.pose_at(25.0);
        assert!((mid.translation.vector - Vector3::new(25.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((mid.rotation.angle() - 0.125).abs() < 1e-12);
        // Clamped beyond the ends.
        assert!((path.pose_at(-5.0).translation.x).abs() < 1e-12);
        assert!((path.pose_at(500.0).translation.x - 100.0).abs() < 1e-12);
    }

    #[test]
    fn progress_is_the_nearest_arc_within_the_window() {
        let path = straight_path();
        let s = path.nearest_arc_mm(&Point3::new(43.2, 4.0, 1.0), 0.0, 100.0);
        assert!((s - 43.2).abs() < 1e-9, "s = {s}");
        // Restricted window.
        let s = path.nearest_arc_mm(&Point3::new(43.2, 4.0, 1.0), 50.0, 100.0);
        assert!((s - 50.0).abs() < 1e-9, "s = {s}");
    }

    #[test]
    fn rejects_bad_paths() {
        let p = Isometry3::identity();
        assert_eq!(SweepPath::new(vec![p], vec![0.0]), Err(PathError::TooFewPoses(1)));
        assert_eq!(
            SweepPath::new(vec![p, p], vec![0.0, 0.0]),
            Err(PathError::BadArcs { index: 1 })
        );
        let bad = Isometry3::translation(f64::NAN, 0.0, 0.0);
        assert_eq!(
            SweepPath::new(vec![p, bad], vec![0.0, 1.0]),
            Err(PathError::NonFinite { index: 1 })
        );
    }
}
