//! The simulated probe: the vessel where the truth says, object-fixed speckle, 50 fps, contact.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::{UltrasoundFrame, UltrasoundSource};
use nalgebra::{Isometry3, Point3, Vector3, Vector4};
use sim_support::{down_at, run_command, twin, twin_with_home};

/// Where the vessel centre line crosses the image plane (probe x = 0), probe frame.
fn vessel_crossing(centerline_object: &[Point3<f64>], probe_from_object: &Isometry3<f64>) -> Point3<f64> {
    let points: Vec<Point3<f64>> = centerline_object.iter().map(|p| probe_from_object * p).collect();
    for w in points.windows(2) {
        if w[0].x.signum() != w[1].x.signum() {
            let u = w[0].x / (w[0].x - w[1].x);
            return w[0] + (w[1] - w[0]) * u;
        }
    }
    panic!("the vessel does not cross the image plane");
}

/// The dark disc around `expected_probe_mm`: the connected region where a 3x3 box mean is below half
/// the gel's grey level, grown from the pixel nearest the expectation. Centre (probe mm) and the
/// radius of a disc of its area.
fn dark_disc(frame: &UltrasoundFrame, expected_probe_mm: &Point3<f64>) -> (Point3<f64>, f64) {
    let image = &frame.image;
    let (w, h) = (i64::from(image.width()), i64::from(image.height()));
    let m = frame.probe_from_image;
    let spacing = m[(1, 0)];
    let expected = m.try_inverse().unwrap() * expected_probe_mm.to_homogeneous();
    let box_mean = |c: i64, r: i64| {
        let mut total = 0.0;
        for dr in -1..=1 {
            for dc in -1..=1 {
                let (x, y) = ((c + dc).clamp(0, w - 1), (r + dr).clamp(0, h - 1));
                total += f64::from(image.get(x as u32, y as u32).unwrap());
            }
        }
        total / 9.0
    };
    let gel = image.pixels().iter().map(|p| f64::from(*p)).sum::<f64>() / (w * h) as f64;
    let dark = |c: i64, r: i64| c >= 0 && r >= 0 && c < w && r < h && box_mean(c, r) < 0.5 * gel;
    let seed = (expected.x.round() as i64, expected.y.round() as i64);
    assert!(dark(seed.0, seed.1), "the expected centre is not dark");
    let mut seen = std::collections::HashSet::from([seed]);
    let mut stack = vec![seed];
    let mut sum = Vector4::zeros();
    while let Some((c, r)) = stack.pop() {
        sum += m * Vector4::new(c as f64, r as f64, 0.0, 1.0);
        for (dc, dr) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let next = (c + dc, r + dr);
            if dark(next.0, next.1) && seen.insert(next) {
                stack.push(next);
            }
        }
    }
    let count = seen.len() as f64;
    let centre = Point3::from((sum / count).xyz());
    (centre, (count / std::f64::consts::PI).sqrt() * spacing)
}

#[test]
fn a_frame_over_the_vessel_shows_a_dark_disc_at_the_true_position() {
    for (x, top_radius) in [(-50.0, 0.0), (60.0, 0.0), (-50.0, 90.0)] {
        let mut scenario = Scenario::default();
        scenario.phantom.top_radius_mm = top_radius;
        let base_from_object = scenario.base_from_object_initial();
        let on_top = base_from_object * Point3::new(x, 2.0, scenario.phantom_shape().top_z_mm(2.0));
        let mut devices = twin_with_home(scenario, down_at(on_top + Vector3::new(0.0, 0.0, 10.0)));
        run_command(&mut devices, down_at(on_top), Some(5.0), 30.0, 2.0);
        let frames = devices.ultrasound.poll().unwrap();
        let last = frames.last().unwrap();
        let probe_from_object =
            (base_from_object.inverse() * devices.handle.base_from_probe_at(last.time_s)).inverse();
        let vessel = &devices.handle.vessels_object()[0];
        let truth = vessel_crossing(&vessel.centerline_mm, &probe_from_object);
        let (centre, radius) = dark_disc(&last.value, &truth);
        let error = (centre - truth).norm();
        eprintln!("vessel x = {x}, R = {top_radius}: centre error {error:.3} mm, radius {radius:.3} mm");
        assert!(
            error < 0.5,
            "x = {x}, R = {top_radius}: centre {centre:.2?} vs {truth:.2?} ({error:.3} mm)"
        );
        assert!(
            (radius - 3.0).abs() < 0.5,
            "x = {x}, R = {top_radius}: radius {radius:.3} mm"
        );
        // The image depth of the crossing: the vessel is ~28 mm below the top, the face 3.3 mm in.
        assert!(truth.z > 20.0 && truth.z < 30.0);
    }
}

#[test]
fn speckle_is_the_same_at_the_same_object_relative_pose_after_the_object_moved() {
    let scenario = Scenario {
        motions: vec![MotionSpec {
            at_progress: 0.5,
            translate_mm: [20.0, 60.0, 10.0],
            rotate_axis: [0.0, 0.0, 1.0],
            rotate_deg: 25.0,
            duration_s: 1.0,
            ..MotionSpec::default()
        }],
        ..Scenario::default()
    };
    let before = scenario.base_from_object_initial();
    // 2 mm into the gel over the vessel, position control.
    let object_from_probe = Isometry3::from_parts(
        nalgebra::Translation3::new(-40.0, 10.0, -2.0),
        marus_drivers::sim::robot::probe_pointing_down(),
    );
    let mut devices = twin_with_home(scenario, before * object_from_probe);
    devices.clock.advance_to(0.1);
    let frame_before = devices.ultrasound.poll().unwrap().pop().unwrap();
    devices.handle.report_sweep_progress(0.5);
    devices.clock.advance_to(1.5);
    let after = devices.handle.base_from_object(1.5);
    assert!((after.translation.vector - before.translation.vector).norm() > 50.0);
    run_command(&mut devices, after * object_from_probe, None, 50.0, 4.0);
    let frame_after = devices.ultrasound.poll().unwrap().pop().unwrap();
    let (a, b) = (
        frame_before.value.image.pixels(),
        frame_after.value.image.pixels(),
    );
    let differing = a.iter().zip(b).filter(|(x, y)| x != y).count();
    let max_difference = a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
    eprintln!(
        "speckle: {differing} of {} pixels differ, by at most {max_difference}",
        a.len()
    );
    assert!(
        differing * 1000 <= a.len(),
        "{differing} of {} pixels differ",
        a.len()
    );
    assert!(max_difference <= 1, "by up to {max_difference} grey levels");
    let mean = a.iter().map(|v| f64::from(*v)).sum::<f64>() / a.len() as f64;
    assert!(mean > 50.0, "the frame has signal (mean {mean:.1})");
    // The comparison can fail: with the image plane 0.5 mm further along, the speckle is different.
    let shifted = after * object_from_probe * nalgebra::Translation3::new(0.5, 0.0, 0.0);
    run_command(&mut devices, shifted, None, 50.0, 1.0);
    let frame_shifted = devices.ultrasound.poll().unwrap().pop().unwrap();
    let c = frame_shifted.value.image.pixels();
    let mean_abs = a
        .iter()
        .zip(c)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64;
    eprintln!("speckle 0.5 mm further: mean |difference| {mean_abs:.2} grey levels");
    assert!(
        mean_abs > 10.0,
        "0.5 mm away differs by {mean_abs:.1} grey levels on average"
    );
}

#[test]
fn frames_are_20_ms_apart_and_none_is_dropped() {
    let mut devices = twin(Scenario::default());
    devices.clock.advance_to(1.0);
    let mut frames = devices.ultrasound.poll().unwrap();
    devices.clock.advance_to(2.0);
    frames.extend(devices.ultrasound.poll().unwrap());
    assert_eq!(frames.len(), 101);
    for (k, f) in frames.iter().enumerate() {
        assert!((f.time_s - 0.02 * k as f64).abs() < 1e-9);
    }
    assert_eq!(devices.ultrasound.dropped_frames(), 0);
}

#[test]
fn no_signal_without_contact_and_the_calibration_spans_the_probe() {
    let mut devices = twin(Scenario::default());
    devices.clock.advance_to(0.2);
    let frames = devices.ultrasound.poll().unwrap();
    // At home the probe is in the air.
    assert!(
        frames
            .iter()
            .all(|f| f.value.image.pixels().iter().all(|p| *p == 0))
    );
    let frame = &frames[0].value;
    assert_eq!((frame.image.width(), frame.image.height()), (150, 200));
    let m = frame.probe_from_image;
    let first = m * Vector4::new(0.0, 0.0, 0.0, 1.0);
    let last = m * Vector4::new(149.0, 199.0, 0.0, 1.0);
    // Pixel centres span 37.25 mm laterally (37.5 mm of array), symmetric about the probe axis, and
    // run from 0.125 mm to 49.875 mm deep.
    assert!((first.y + 18.625).abs() < 1e-12 && (last.y - 18.625).abs() < 1e-12);
    assert!((first.z - 0.125).abs() < 1e-12 && (last.z - 49.875).abs() < 1e-12);
    assert!(first.x == 0.0 && m.fixed_view::<3, 3>(0, 0).determinant() > 0.0);
    assert!(frame.reference_from_image.is_none());
}
