//! Pairing ultrasound images with tracking transforms by timestamp (PLUS Server streams them as separate
//! messages).
//!
//! The rule, for an image at time `t` and a transform stream with samples `(t_i, M_i)`, all on the
//! sender's clock:
//! 1. a sample at `t` (within 1 us) is used as it is: PLUS Server resamples its tracker onto each video
//!    frame and sends the frame's transforms with the frame's own timestamp, so this is the normal case;
//! 2. otherwise, when samples bracket `t` and both are within `tolerance_s` of it, the pose is interpolated
//!    (translation linearly, rotation by quaternion slerp), as PLUS's `vtkPlusBuffer` does for its own
//!    tracker buffers; non-rigid matrices are not interpolated, the nearer one is taken;
//! 3. otherwise the nearest sample within `tolerance_s` is used (the stream ended, or a one-sided gap);
//! 4. otherwise the image has no pose: it is counted as unpaired and not delivered.
//!
//! A decision waits while the stream could still bring a sample after `t` (the transform may arrive after
//! its image): until a sample at or after `t` arrives, the stream moves past `t + tolerance_s`, or the
//! connection ends ([`PoseTrack::lookup`] with `final_decision`).

use std::collections::VecDeque;

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};

/// Samples closer than this to the image time are the image's own transform.
const SAME_TIME_S: f64 = 1e-6;

/// Most samples kept per stream (a 1 kHz tracker for 10 s).
const MAX_SAMPLES: usize = 10_000;

/// The outcome of looking a pose up.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseLookup {
    /// A pose for the requested time, and how it was obtained.
    Found(Matrix4<f64>, PoseMatch),
    /// A sample after the requested time may still arrive.
    Wait,
    /// No sample within the tolerance.
    Missing,
}

/// How a pose was matched to an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseMatch {
    /// A sample with the image's timestamp.
    Exact,
    /// Interpolated between two bracketing samples.
    Interpolated,
    /// The nearest sample within the tolerance.
    Nearest,
}

/// The recent samples of one transform stream.
#[derive(Debug, Clone, Default)]
pub struct PoseTrack {
    samples: VecDeque<(f64, Matrix4<f64>)>,
}

impl PoseTrack {
    /// An empty track.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a sample (kept sorted by time; a sample with the same time replaces the older one).
    pub fn push(&mut self, time_s: f64, matrix: Matrix4<f64>) {
        let at = self.samples.partition_point(|(t, _)| *t < time_s);
        match self.samples.get_mut(at) {
            Some(slot) if (slot.0 - time_s).abs() < SAME_TIME_S => slot.1 = matrix,
            _ => self.samples.insert(at, (time_s, matrix)),
        }
        while self.samples.len() > MAX_SAMPLES {
            self.samples.pop_front();
        }
    }

    /// Number of samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Forgets samples older than `time_s` except the newest of them (still needed to bracket).
    pub fn forget_before(&mut self, time_s: f64) {
        while self.samples.len() > 1 && self.samples[1].0 < time_s {
            self.samples.pop_front();
        }
    }

    /// The pose at `time_s` (see the module docs). `stream_time_s` is the newest time seen on any stream
    /// of the sender; `final_decision` forbids waiting (the connection ended).
    pub fn lookup(
        &self,
        time_s: f64,
        tolerance_s: f64,
        stream_time_s: f64,
        final_decision: bool,
    ) -> PoseLookup {
        let after_index = self.samples.partition_point(|(t, _)| *t < time_s - SAME_TIME_S);
        let after = self.samples.get(after_index);
        let before = after_index.checked_sub(1).and_then(|i| self.samples.get(i));
        if let Some((t, m)) = after
            && (t - time_s).abs() <= SAME_TIME_S
        {
            return PoseLookup::Found(*m, PoseMatch::Exact);
        }
        if let (Some((t0, m0)), Some((t1, m1))) = (before, after)
            && time_s - t0 <= tolerance_s
            && t1 - time_s <= tolerance_s
        {
            let alpha = (time_s - t0) / (t1 - t0);
            return match interpolate_rigid(m0, m1, alpha) {
                Some(m) => PoseLookup::Found(m, PoseMatch::Interpolated),
                None => PoseLookup::Found(if alpha < 0.5 { *m0 } else { *m1 }, PoseMatch::Nearest),
            };
        }
        if after.is_none() && !final_decision && stream_time_s <= time_s + tolerance_s {
            return PoseLookup::Wait;
        }
        let nearest = [before, after]
            .into_iter()
            .flatten()
            .map(|(t, m)| ((t - time_s).abs(), m))
            .filter(|(dt, _)| *dt <= tolerance_s)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        match nearest {
            Some((_, m)) => PoseLookup::Found(*m, PoseMatch::Nearest),
            None => PoseLookup::Missing,
        }
    }
}

/// The rotation of a rigid 4x4, or `None` when its 3x3 part is not a rotation (within 1e-4).
fn rotation_of(m: &Matrix4<f64>) -> Option<UnitQuaternion<f64>> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthonormal = (r.transpose() * r - Matrix3::identity()).abs().max() < 1e-4;
    (orthonormal && r.determinant() > 0.0)
        .then(|| UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)))
}

/// Interpolates two rigid transforms; `None` if either is not rigid.
pub fn interpolate_rigid(m0: &Matrix4<f64>, m1: &Matrix4<f64>, alpha: f64) -> Option<Matrix4<f64>> {
    let (q0, q1) = (rotation_of(m0)?, rotation_of(m1)?);
    let q = q0.try_slerp(&q1, alpha, 1e-12).unwrap_or(q0);
    let t0: Vector3<f64> = m0.fixed_view::<3, 1>(0, 3).into_owned();
    let t1: Vector3<f64> = m1.fixed_view::<3, 1>(0, 3).into_owned();
    let mut out = q.to_homogeneous();
    out.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(t0 + (t1 - t0) * alpha));
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn pose(angle_rad: f64, x_mm: f64) -> Matrix4<f64> {
        (Translation3::new(x_mm, 0.0, 0.0) * UnitQuaternion::from_euler_angles(0.0, 0.0, angle_rad))
            .to_homogeneous()
    }

    #[test]
    fn exact_interpolated_nearest_wait_and_missing() {
        let mut track = PoseTrack::new();
        track.push(1.0, pose(0.0, 0.0));
        track.push(1.1, pose(0.2, 10.0));
        let tol = 0.06;
        assert_eq!(
            track.lookup(1.1, tol, 1.1, false),
            PoseLookup::Found(pose(0.2, 10.0), PoseMatch::Exact)
        );
        match track.lookup(1.05, tol, 1.1, false) {
            PoseLookup::Found(m, PoseMatch::Interpolated) => {
                assert!((m - pose(0.1, 5.0)).abs().max() < 1e-12, "{m}");
            }
            other => panic!("{other:?}"),
        }
        // 1.13: after the newest sample, the stream has not moved past 1.13 + tol: wait.
        assert_eq!(track.lookup(1.13, tol, 1.13, false), PoseLookup::Wait);
        // ... once it has (or the connection ended), the nearest within tolerance is used.
        assert_eq!(
            track.lookup(1.13, tol, 1.3, false),
            PoseLookup::Found(pose(0.2, 10.0), PoseMatch::Nearest)
        );
        assert_eq!(
            track.lookup(1.13, tol, 1.13, true),
            PoseLookup::Found(pose(0.2, 10.0), PoseMatch::Nearest)
        );
        assert_eq!(track.lookup(1.3, tol, 1.4, false), PoseLookup::Missing);
        assert_eq!(PoseTrack::new().lookup(1.0, tol, 2.0, false), PoseLookup::Missing);
        // A gap wider than twice the tolerance: nothing within tolerance on either side.
        let mut gap = PoseTrack::new();
        gap.push(0.0, pose(0.0, 0.0));
        gap.push(1.0, pose(0.0, 1.0));
        assert_eq!(gap.lookup(0.5, tol, 1.0, false), PoseLookup::Missing);
    }

    #[test]
    fn samples_stay_sorted_and_old_ones_are_forgotten() {
        let mut track = PoseTrack::new();
        for t in [3.0, 1.0, 2.0, 2.0] {
            track.push(t, pose(0.0, t));
        }
        assert_eq!(track.len(), 3);
        track.forget_before(2.5);
        assert_eq!(track.len(), 2, "keeps the last sample before 2.5 to bracket");
        assert_eq!(
            track.lookup(2.0, 0.01, 3.0, false),
            PoseLookup::Found(pose(0.0, 2.0), PoseMatch::Exact)
        );
    }
}
