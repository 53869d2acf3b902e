//! The simulated probe: the vessel where the truth says, object-fixed speckle, 50 fps, contact.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::sim::robot::probe_pointing_down;
use marus_drivers::sim::scenario::MotionSpec;
use marus_drivers::sim::ultrasound::{render_bmode, render_lumen_mask};
use marus_drivers::sim::{BmodeGeometry, Scenario, SimPhantom, UltrasoundOptions};
use marus_drivers::{UltrasoundFrame, UltrasoundSource};
use marus_engine::GrayImage;
use marus_pipeline::vessel::{LumenSegmenter, SegmenterParams};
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

/// The centre line's y and z at object x (the vessel runs along x).
fn vessel_yz_at(centerline: &[Point3<f64>], x: f64) -> (f64, f64) {
    for w in centerline.windows(2) {
        if (w[0].x..=w[1].x).contains(&x) {
            let u = (x - w[0].x) / (w[1].x - w[0].x);
            let p = w[0] + (w[1] - w[0]) * u;
            return (p.y, p.z);
        }
    }
    panic!("x = {x} is beyond the vessel");
}

/// The unit direction of the centre line's segment at object x.
fn vessel_direction_at(centerline: &[Point3<f64>], x: f64) -> Vector3<f64> {
    let w = centerline
        .windows(2)
        .find(|w| (w[0].x..=w[1].x).contains(&x))
        .unwrap();
    (w[1] - w[0]).normalize()
}

/// Pixels set in both masks, and in each.
fn overlap(a: &GrayImage, b: &GrayImage) -> (usize, usize, usize) {
    let (mut both, mut in_a, mut in_b) = (0, 0, 0);
    for (p, q) in a.pixels().iter().zip(b.pixels()) {
        both += usize::from(*p == 255 && *q == 255);
        in_a += usize::from(*p == 255);
        in_b += usize::from(*q == 255);
    }
    (both, in_a, in_b)
}

fn mask_centroid_px(mask: &GrayImage) -> Option<[f64; 2]> {
    let w = mask.width() as usize;
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (i, p) in mask.pixels().iter().enumerate() {
        if *p == 255 {
            sx += (i % w) as f64;
            sy += (i / w) as f64;
            n += 1;
        }
    }
    (n > 0).then(|| [sx / n as f64, sy / n as f64])
}

/// The segmenter on a sweep along the default scenario's vessel, 100 frames over 100 mm with the probe
/// pointing down `indentation_mm` into the gel and turned `yaw_deg` about the vertical (the image
/// plane cuts the vessel obliquely: an ellipse), against the twin's true lumen: per-frame Dice, the
/// centroid error (mm) of the frames with a lumen, and the uncoupled columns seen.
fn sweep_along_the_vessel(
    top_radius_mm: f64,
    indentation_mm: f64,
    yaw_deg: f64,
) -> (Vec<f64>, Vec<f64>, usize) {
    let mut scenario = Scenario::default();
    scenario.phantom.top_radius_mm = top_radius_mm;
    let phantom = SimPhantom::from_scenario(&scenario);
    let options = UltrasoundOptions::default();
    let geometry = BmodeGeometry::new(&options, scenario.sweep.image_depth_mm);
    let pixel_mm = geometry.pixel_mm;
    let mut segmenter = LumenSegmenter::new(SegmenterParams::default(), [pixel_mm, pixel_mm]).unwrap();
    let centerline = &phantom.vessels[0].centerline_mm;
    let (mut dice, mut centre_errors_mm, mut uncoupled_columns) = (Vec::new(), Vec::new(), 0);
    for k in 0..100 {
        let x = -50.0 + f64::from(k);
        let (y, _) = vessel_yz_at(centerline, x);
        let top = phantom.top_point(nalgebra::Point2::new(x, y));
        let yaw = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians());
        let object_from_probe = Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, top.z - indentation_mm),
            yaw * probe_pointing_down(),
        );
        let frame = render_bmode(&phantom, &object_from_probe, &geometry, &options);
        let truth = render_lumen_mask(&phantom, &object_from_probe, &geometry, &options);
        let width = frame.width() as usize;
        uncoupled_columns += (0..width)
            .filter(|c| frame.pixels().iter().skip(*c).step_by(width).all(|p| *p == 0))
            .count();
        let found = segmenter.segment(&frame);
        let (both, in_found, in_truth) = overlap(&found.mask, &truth);
        // The truth itself: a plane cuts a tube of radius r in an ellipse of area pi r² / |cos a|, a the
        // angle between the centre line and the plane's normal (the probe's x axis); near a bend of the
        // centre line (within 5 mm) the section is the union of two such ellipses.
        let truth_mm2 = in_truth as f64 * pixel_mm * pixel_mm;
        let normal = object_from_probe.rotation * Vector3::x();
        let cos_angle = vessel_direction_at(centerline, x).dot(&normal).abs();
        let section_mm2 = std::f64::consts::PI * 9.0 / cos_angle;
        if centerline.iter().all(|p| (p.x - x).abs() > 5.0) {
            assert!(
                (truth_mm2 - section_mm2).abs() < 0.02 * section_mm2,
                "frame {k}: true lumen {truth_mm2:.2} mm² for a {section_mm2:.2} mm² section"
            );
        }
        dice.push(2.0 * both as f64 / (in_found + in_truth) as f64);
        if let (Some(c), Some(t)) = (found.centroid_px, mask_centroid_px(&truth)) {
            centre_errors_mm.push((c[0] - t[0]).hypot(c[1] - t[1]) * pixel_mm);
        }
    }
    (dice, centre_errors_mm, uncoupled_columns)
}

fn percentile(values: &[f64], fraction: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((sorted.len() - 1) as f64 * fraction).round() as usize]
}

#[test]
fn the_lumen_segmenter_finds_the_twins_vessel_along_a_sweep() {
    // Flat top 2 mm deep (every column couples); the 90 mm cylinder top 1 mm deep, where the outer
    // columns lose contact and give black bands at the sides; the flat top cut at 40 degrees.
    for (top_radius_mm, indentation_mm, yaw_deg) in [(0.0, 2.0, 0.0), (90.0, 1.0, 0.0), (0.0, 2.0, 40.0)] {
        let (dice, errors_mm, uncoupled) = sweep_along_the_vessel(top_radius_mm, indentation_mm, yaw_deg);
        let mean = dice.iter().sum::<f64>() / dice.len() as f64;
        let p5 = percentile(&dice, 0.05);
        let worst = percentile(&dice, 0.0);
        let error_p95 = percentile(&errors_mm, 0.95);
        let error_max = percentile(&errors_mm, 1.0);
        eprintln!(
            "top radius {top_radius_mm} mm, {indentation_mm} mm deep, yaw {yaw_deg} deg: {} of {} frames with a lumen; \
             Dice mean {mean:.4}, p5 {p5:.4}, min {worst:.4}; centroid error p95 {error_p95:.3} mm, \
             max {error_max:.3} mm; {uncoupled} uncoupled columns over the sweep",
            errors_mm.len(),
            dice.len()
        );
        // The twin's lumen is anechoic (grey 0 to 7) and each pixel samples its centre point, so its
        // edge is crisp: the bounds hold the measured Dice (0.996 to 1) with a margin, far above what
        // real frames with partial-volume edges and lumen clutter would give.
        assert_eq!(errors_mm.len(), dice.len(), "frames without a lumen");
        assert!(mean >= 0.98, "mean Dice {mean:.4}");
        assert!(p5 >= 0.95, "5th-percentile Dice {p5:.4}");
        assert!(
            error_max < 0.1,
            "largest centroid error {error_max:.3} mm (0.4 pixel)"
        );
        if top_radius_mm > 0.0 {
            assert!(
                uncoupled > 0,
                "the curved top gave no uncoupled columns to reject"
            );
        }
    }
}
