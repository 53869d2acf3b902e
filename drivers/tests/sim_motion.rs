//! Scripted object motion: the ground truth follows the script, smoothly, triggered by the progress.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::MotionSpec;
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use sim_support::{down_at, run_command, twin, twin_with_home};

fn two_motions() -> Scenario {
    Scenario {
        motions: vec![
            MotionSpec {
                at_progress: 0.4,
                translate_mm: [0.0, 80.0, 0.0],
                rotate_axis: [0.0, 0.0, 1.0],
                rotate_deg: 20.0,
                about_mm: [0.0, 0.0, 0.0],
                duration_s: 2.0,
            },
            MotionSpec {
                at_progress: 0.4,
                translate_mm: [-30.0, 0.0, 0.0],
                rotate_axis: [1.0, 0.0, 0.0],
                rotate_deg: -10.0,
                about_mm: [100.0, 0.0, -70.0],
                duration_s: 1.5,
            },
        ],
        ..Scenario::default()
    }
}

/// Object points spread over the block, to compare poses by where they put the object.
fn probes() -> Vec<Point3<f64>> {
    vec![
        Point3::origin(),
        Point3::new(160.0, 55.0, 0.0),
        Point3::new(-160.0, -55.0, -70.0),
        Point3::new(50.0, -20.0, -30.0),
    ]
}

fn max_distance(a: &nalgebra::Isometry3<f64>, b: &nalgebra::Isometry3<f64>) -> f64 {
    probes()
        .iter()
        .map(|p| (a * p - b * p).norm())
        .fold(0.0, f64::max)
}

#[test]
fn base_from_object_follows_the_script() {
    let scenario = two_motions();
    let initial = scenario.base_from_object_initial();
    let devices = twin(scenario);
    devices.clock.advance_to(1.0);
    assert_eq!(devices.handle.motion_start_times_s(), vec![None, None]);
    devices.handle.report_sweep_progress(0.4);
    devices.clock.advance_to(6.0);
    let starts: Vec<f64> = devices
        .handle
        .motion_start_times_s()
        .into_iter()
        .map(Option::unwrap)
        .collect();
    // The first starts at the first step after the report, the second at the first step after the first ends.
    assert!((starts[0] - (1.0 + 1.0 / 600.0)).abs() < 1e-9, "{starts:?}");
    assert!(
        starts[1] >= starts[0] + 2.0 && starts[1] < starts[0] + 2.0 + 1.0 / 600.0 + 1e-9,
        "{starts:?}"
    );

    let h = &devices.handle;
    assert!(max_distance(&h.base_from_object(starts[0]), &initial) < 1e-6);
    assert!(max_distance(&h.base_from_object(0.5), &initial) < 1e-6);
    // After the first: T(0, 80, 0) * initial * Rz(20°) (about the object origin).
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 20f64.to_radians());
    let after_first = Translation3::new(0.0, 80.0, 0.0)
        * initial
        * nalgebra::Isometry3::from_parts(Translation3::identity(), turn);
    assert!(max_distance(&h.base_from_object(starts[0] + 2.0), &after_first) < 1e-6);
    assert!(max_distance(&h.base_from_object(starts[1]), &after_first) < 1e-6);
    // After the second: a turn of -10° about the object x axis through (100, 0, -70), then T(-30, 0, 0).
    let about = Vector3::new(100.0, 0.0, -70.0);
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -10f64.to_radians());
    let about_pivot = nalgebra::Isometry3::from_parts(Translation3::from(about - tilt * about), tilt);
    let after_second = Translation3::new(-30.0, 0.0, 0.0) * after_first * about_pivot;
    assert!(max_distance(&h.base_from_object(starts[1] + 1.5), &after_second) < 1e-6);
    assert!(max_distance(&h.base_from_object(6.0), &after_second) < 1e-6);
    // The object origin is the first rotation's pivot, so it moves along the translation only.
    for k in 0..=40 {
        let t = starts[0] + 2.0 * f64::from(k) / 40.0;
        let origin = h.base_from_object(t) * Point3::origin();
        let along = origin - initial * Point3::origin();
        assert!(along.x.abs() < 1e-9 && along.z.abs() < 1e-9 && along.y >= -1e-9 && along.y <= 80.0 + 1e-9);
    }
    assert!(h.object_moving_at(starts[0] + 1.0) && !h.object_moving_at(starts[0] - 0.1));
}

#[test]
fn the_motion_is_smooth() {
    let scenario = two_motions();
    let devices = twin(scenario);
    devices.handle.report_sweep_progress(1.0);
    devices.clock.advance_to(5.0);
    let h = &devices.handle;
    let dt = 0.001;
    let corner = Point3::new(160.0, 55.0, 0.0);
    let positions: Vec<Point3<f64>> = (0..5000)
        .map(|k| h.base_from_object(f64::from(k) * dt) * corner)
        .collect();
    let speeds: Vec<f64> = positions.windows(2).map(|w| (w[1] - w[0]).norm() / dt).collect();
    let accelerations: Vec<f64> = speeds.windows(2).map(|w| (w[1] - w[0]).abs() / dt).collect();
    let max_speed = speeds.iter().copied().fold(0.0, f64::max);
    let max_accel = accelerations.iter().copied().fold(0.0, f64::max);
    // The first motion moves this corner at most |t + w x r| = 137 mm per unit of the profile over 2 s;
    // the quintic's slope peaks at 1.875.
    assert!(
        max_speed < 1.875 * 140.0 / 2.0 && max_speed > 100.0,
        "peak speed {max_speed:.1} mm/s"
    );
    // Bounded acceleration (no jump in velocity anywhere, including at the starts and ends).
    assert!(max_accel < 400.0, "peak |d speed / dt| {max_accel:.1} mm/s²");
    assert!(speeds[0] == 0.0 && speeds[4998] == 0.0);
}

#[test]
fn no_motion_before_its_progress() {
    let devices = twin(two_motions());
    devices.handle.report_sweep_progress(0.39);
    devices.clock.advance_to(10.0);
    assert_eq!(devices.handle.motion_start_times_s(), vec![None, None]);
    devices.handle.report_sweep_progress(0.2);
    assert!(
        (devices.handle.sweep_progress() - 0.39).abs() < 1e-12,
        "progress never decreases"
    );
}

#[test]
fn the_probe_passing_along_the_planned_path_triggers_the_motion() {
    let scenario = Scenario {
        motions: vec![MotionSpec {
            at_progress: 0.25,
            translate_mm: [0.0, 30.0, 0.0],
            duration_s: 1.0,
            ..MotionSpec::default()
        }],
        ..Scenario::default()
    };
    let base_from_object = scenario.base_from_object_initial();
    // A straight planned path along the block's centre line, 300 mm long.
    let path: Vec<Point3<f64>> = (0..=30)
        .map(|k| base_from_object * Point3::new(-150.0 + 10.0 * f64::from(k), 0.0, 0.0))
        .collect();
    let start = path[0];
    let mut devices = twin_with_home(scenario, down_at(start + Vector3::new(0.0, 0.0, 10.0)));
    devices.handle.set_planned_path(&path);
    run_command(&mut devices, down_at(start), Some(5.0), 30.0, 1.5);
    assert_eq!(devices.handle.motion_start_times_s(), vec![None]);
    // Slide along x at 20 mm/s: 25 % of 300 mm is 75 mm, about 3.75 s in.
    let slide_start = devices.handle.time_s();
    run_command(&mut devices, down_at(path[15]), Some(5.0), 20.0, 5.0);
    let started = devices.handle.motion_start_times_s()[0].unwrap();
    let probe_x_at_start = devices.handle.base_from_probe_at(started).translation.vector.x - start.x;
    assert!(
        (probe_x_at_start - 75.0).abs() < 1.0,
        "started with the probe {probe_x_at_start:.2} mm along"
    );
    assert!(started > slide_start + 3.0 && started < slide_start + 4.5);
}
