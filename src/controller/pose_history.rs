//! A short history of measured robot poses, to give each ultrasound frame the probe pose at its own
//! acquisition time (the robot state and the images arrive on different clocks and rates).

use std::collections::VecDeque;

use nalgebra::{Isometry3, Translation3};

/// Measured `base_from_probe` poses with their times, oldest first.
#[derive(Debug, Clone)]
pub struct PoseHistory {
    samples: VecDeque<(f64, Isometry3<f64>)>,
    keep_s: f64,
}

impl PoseHistory {
    /// Keeps `keep_s` seconds of history.
    pub fn new(keep_s: f64) -> Self {
        Self {
            samples: VecDeque::new(),
            keep_s,
        }
    }

    /// Adds a measurement; out-of-order samples are ignored (a driver must deliver in order).
    pub fn push(&mut self, time_s: f64, base_from_probe: Isometry3<f64>) {
        if self.samples.back().is_some_and(|(t, _)| *t >= time_s) {
            return;
        }
        self.samples.push_back((time_s, base_from_probe));
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| *t < time_s - self.keep_s)
        {
            self.samples.pop_front();
        }
    }

    /// The newest sample.
    pub fn latest(&self) -> Option<&(f64, Isometry3<f64>)> {
        self.samples.back()
    }

    /// The pose at `time_s`, interpolated between the two samples around it. `None` when `time_s` is
    /// outside the history by more than `max_extrapolation_s` (the frame cannot be placed reliably).
    pub fn at(&self, time_s: f64, max_extrapolation_s: f64) -> Option<Isometry3<f64>> {
        let (first, last) = (self.samples.front()?, self.samples.back()?);
        if time_s <= first.0 {
            return (first.0 - time_s <= max_extrapolation_s).then_some(first.1);
        }
        if time_s >= last.0 {
            return (time_s - last.0 <= max_extrapolation_s).then_some(last.1);
        }
        let i = self.samples.partition_point(|(t, _)| *t <= time_s);
        let ((t0, p0), (t1, p1)) = (&self.samples[i - 1], &self.samples[i]);
        let a = (time_s - t0) / (t1 - t0);
        let translation = p0.translation.vector.lerp(&p1.translation.vector, a);
        Some(Isometry3::from_parts(
            Translation3::from(translation),
            p0.rotation.slerp(&p1.rotation, a),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_between_samples_and_refuses_far_extrapolation() {
        let mut h = PoseHistory::new(1.0);
        h.push(0.0, Isometry3::translation(0.0, 0.0, 0.0));
        h.push(0.01, Isometry3::translation(1.0, 0.0, 0.0));
        h.push(0.005, Isometry3::translation(99.0, 0.0, 0.0)); // out of order: ignored
        let p = h.at(0.0025, 0.0).unwrap();
        assert!((p.translation.x - 0.25).abs() < 1e-12);
        assert!(h.at(0.012, 0.005).is_some());
        assert!(h.at(0.05, 0.005).is_none());
        // Old samples are dropped.
        h.push(2.0, Isometry3::translation(2.0, 0.0, 0.0));
        assert!(h.at(0.005, 0.0).is_none());
    }
}
