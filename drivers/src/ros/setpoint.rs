//! The setpoint stream's step: the driver never hands the robot a far target. Each tick it moves the
//! published setpoint toward the commanded pose by at most `speed x period` (translation) and
//! `rotation speed x period` (rotation), along the straight blend of the two (both finish together),
//! so the probe's speed is capped on our side whatever the robot's own limits are.

use nalgebra::{Isometry3, Translation3};

/// The pose one step from `from` toward `to`: translation by at most `max_step_mm`, rotation by at most
/// `max_step_rad`, the same fraction of the way for both. Returns `to` once it is within one step.
pub fn step_toward(
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    max_step_mm: f64,
    max_step_rad: f64,
) -> Isometry3<f64> {
    let delta = to.translation.vector - from.translation.vector;
    let distance_mm = delta.norm();
    let angle_rad = from.rotation.angle_to(&to.rotation);
    let mut fraction: f64 = 1.0;
    if distance_mm > max_step_mm {
        fraction = fraction.min(max_step_mm / distance_mm);
    }
    if angle_rad > max_step_rad {
        fraction = fraction.min(max_step_rad / angle_rad);
    }
    if fraction >= 1.0 {
        return *to;
    }
    let fraction = fraction.max(0.0);
    let translation = Translation3::from(from.translation.vector + delta * fraction);
    // slerp is undefined for opposite rotations (angle = pi): then any great circle works, so nudge.
    let rotation = from
        .rotation
        .try_slerp(&to.rotation, fraction, 1e-9)
        .unwrap_or_else(|| from.rotation.nlerp(&to.rotation, fraction));
    Isometry3::from_parts(translation, rotation)
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn steps_are_capped_and_end_exactly_on_the_target() {
        let from = Isometry3::translation(500.0, 0.0, 300.0);
        let to = Isometry3::from_parts(
            Translation3::new(530.0, 40.0, 300.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.2),
        );
        // 50 mm total at 1 mm per step, 0.2 rad at 0.01 rad per step: the rotation needs 20 steps, the
        // translation 50, so every step is 1 mm and 0.004 rad.
        let mut pose = from;
        let mut steps = 0;
        while pose != to {
            let next = step_toward(&pose, &to, 1.0, 0.01);
            let step_mm = (next.translation.vector - pose.translation.vector).norm();
            let step_rad = pose.rotation.angle_to(&next.rotation);
            assert!(step_mm <= 1.0 + 1e-9, "{step_mm}");
            assert!(step_rad <= 0.01 + 1e-9, "{step_rad}");
            pose = next;
            steps += 1;
            assert!(steps <= 51);
        }
        assert_eq!(steps, 50);
        // On the straight line from start to target.
        let mid = step_toward(&from, &to, 25.0, 1.0);
        assert!((mid.translation.vector - Vector3::new(515.0, 20.0, 300.0)).norm() < 1e-9);
        assert!((from.rotation.angle_to(&mid.rotation) - 0.1).abs() < 1e-9);
    }

    #[test]
    fn rotation_limited_steps_hold_the_translation_back() {
        let from = Isometry3::identity();
        let to = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 1.0),
        );
        let next = step_toward(&from, &to, 10.0, 0.1);
        assert!((next.translation.vector.x - 0.1).abs() < 1e-9);
        assert!((next.rotation.angle() - 0.1).abs() < 1e-9);
    }
}
