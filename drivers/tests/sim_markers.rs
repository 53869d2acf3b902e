//! The simulated marker source: noise statistics, occlusion by the probe and arm, ids, IR detection.
#![allow(clippy::unwrap_used, missing_docs)]

mod sim_support;

use marus_drivers::MarkerSource;
use marus_drivers::sim::{MarkerMode, Scenario, SimDevices, SimOptions};
use nalgebra::{Point3, Vector3};
use sim_support::{down_at, twin};

fn with_ids() -> SimOptions {
    let mut options = SimOptions::default();
    options.markers.report_ids = true;
    options
}

#[test]
fn noise_across_and_along_the_optical_axis_matches_marker_sd() {
    let scenario = Scenario::default();
    let mut devices = SimDevices::new(scenario, with_ids()).unwrap();
    devices.clock.advance_to(20.0);
    let sets = devices.markers.poll().unwrap();
    assert_eq!(sets.len(), 601, "30 Hz for 20 s");
    let mut residuals: Vec<Vector3<f64>> = Vec::new();
    for set in &sets {
        let truth = devices.handle.markers_camera_mm(set.time_s);
        assert_eq!(
            set.value.len(),
            5,
            "nothing hides the markers with the probe at home"
        );
        for observation in &set.value {
            residuals.push(observation.position_camera_mm - truth[observation.id.unwrap() as usize]);
        }
    }
    let n = residuals.len() as f64;
    let mean = residuals.iter().sum::<Vector3<f64>>() / n;
    let sd = |axis: usize| {
        (residuals
            .iter()
            .map(|r| (r[axis] - mean[axis]).powi(2))
            .sum::<f64>()
            / n)
            .sqrt()
    };
    let (sd_x, sd_y, sd_z) = (sd(0), sd(1), sd(2));
    eprintln!(
        "marker noise sd: x {sd_x:.4}, y {sd_y:.4}, z {sd_z:.4} mm over {} samples; mean {mean:.4?}",
        residuals.len()
    );
    // The camera looks straight down: its optical axis is z.
    assert!((sd_x / 0.7 - 1.0).abs() < 0.1, "across (x): {sd_x:.3} mm");
    assert!((sd_y / 0.7 - 1.0).abs() < 0.1, "across (y): {sd_y:.3} mm");
    assert!((sd_z / 1.5 - 1.0).abs() < 0.1, "along (z): {sd_z:.3} mm");
    assert!(
        mean.x.abs() < 0.05 && mean.y.abs() < 0.05 && mean.z.abs() < 0.1,
        "unbiased: {mean:.3?}"
    );
    let timestamps_ok = sets
        .windows(2)
        .all(|w| (w[1].time_s - w[0].time_s - 1.0 / 30.0).abs() < 1e-9);
    assert!(timestamps_ok);
}

#[test]
fn markers_under_the_probe_disappear_and_come_back() {
    let scenario = Scenario::default();
    let base_from_object = scenario.base_from_object_initial();
    let mut devices = SimDevices::new(scenario, with_ids()).unwrap();
    // Marker 2 rests at (-60, 40); hold the probe face 20 mm above the top of that sphere.
    let over_marker = base_from_object * Point3::new(-60.0, 40.0, 11.5 + 20.0);
    let home = devices.handle.base_from_probe();
    sim_support::run_command(&mut devices, down_at(over_marker), None, 100.0, 6.0);
    devices.markers.poll().unwrap();
    assert_eq!(
        devices.handle.markers_visible_now(),
        vec![true, true, false, true, true]
    );
    devices.clock.advance_to(7.0);
    let hidden = devices.markers.poll().unwrap();
    assert_eq!(hidden.len(), 30);
    for set in &hidden {
        let ids: Vec<u32> = set.value.iter().map(|o| o.id.unwrap()).collect();
        let mut sorted = ids.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, vec![0, 1, 3, 4], "at {:.3} s", set.time_s);
    }
    sim_support::run_command(&mut devices, home, None, 100.0, 5.0);
    devices.markers.poll().unwrap();
    devices.clock.advance_to(13.0);
    let back = devices.markers.poll().unwrap();
    assert!(back.iter().all(|set| set.value.len() == 5));
}

#[test]
fn without_ids_the_sets_come_in_image_scan_order() {
    let mut devices = twin(Scenario::default());
    devices.clock.advance_to(0.5);
    let sets = devices.markers.poll().unwrap();
    let intrinsics = devices.handle.intrinsics();
    for set in &sets {
        assert!(set.value.iter().all(|o| o.id.is_none()));
        let rows: Vec<f64> = set
            .value
            .iter()
            .map(|o| intrinsics.project(&o.position_camera_mm).unwrap().y)
            .collect();
        // Noise moves a projection by ~1 px; markers are tens of pixels apart in the image.
        assert!(rows.windows(2).all(|w| w[0] < w[1] + 2.0), "{rows:?}");
    }
}

#[test]
fn ir_detection_finds_the_markers_in_the_rendered_frame() {
    let scenario = Scenario::default();
    let mut options = SimOptions::default();
    options.markers.mode = MarkerMode::IrDetection;
    let mut devices = SimDevices::new(scenario, options).unwrap();
    devices.clock.advance_to(0.1);
    let sets = devices.markers.poll().unwrap();
    assert_eq!(sets.len(), 1, "one set at t = 0 (5 Hz)");
    let truth = devices.handle.markers_camera_mm(0.0);
    let found = &sets[0].value;
    assert_eq!(found.len(), 5);
    for t in &truth {
        let nearest = found
            .iter()
            .map(|o| (o.position_camera_mm - t).norm())
            .fold(f64::INFINITY, f64::min);
        eprintln!("IR detection: {nearest:.3} mm from the truth");
        assert!(
            nearest < 1.0,
            "marker at {t:.1?}: nearest detection {nearest:.2} mm away"
        );
    }
}

/// Slides the probe along the drawn line at 20 mm/s under 5 N and returns, per marker, the object x
/// of the probe whenever that marker was hidden, and the most markers hidden at once.
fn hidden_along_the_line(scenario: Scenario) -> (Vec<Vec<f64>>, usize) {
    use marus_drivers::RobotArm;
    let base_from_object = scenario.base_from_object_initial();
    let phantom = scenario.phantom_shape();
    let line: Vec<Point3<f64>> = scenario
        .line_points_xy()
        .iter()
        .map(|xy| base_from_object * phantom.top_point(*xy))
        .collect();
    let mut devices = sim_support::twin_with_home(scenario, down_at(line[0] + Vector3::new(0.0, 0.0, 10.0)));
    sim_support::run_command(&mut devices, down_at(line[0]), Some(5.0), 30.0, 1.0);
    let mut hidden = vec![Vec::new(); 5];
    let mut most = 0;
    for w in line.windows(2) {
        let target = sim_support::command(down_at(w[1]), Some(5.0), 20.0);
        devices.robot.command(&target).unwrap();
        let steps = ((w[1] - w[0]).norm() / 20.0 / 0.05).ceil() as usize + 4;
        for _ in 0..steps {
            devices.clock.advance(0.05);
            let x = (base_from_object.inverse() * devices.handle.base_from_probe() * Point3::origin()).x;
            let visible = devices.handle.markers_visible_now();
            most = most.max(visible.iter().filter(|v| !**v).count());
            for (i, v) in visible.iter().enumerate() {
                if !v {
                    hidden[i].push(x);
                }
            }
        }
    }
    (hidden, most)
}

#[test]
fn during_the_demo_sweep_at_most_one_marker_is_hidden_at_a_time() {
    let span = |xs: &[f64]| {
        let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let (hidden, most) = hidden_along_the_line(Scenario::builtin_demo());
    for (i, xs) in hidden.iter().enumerate() {
        if !xs.is_empty() {
            let (lo, hi) = span(xs);
            eprintln!("demo: marker {i} hidden with the probe at x in [{lo:.0}, {hi:.0}] mm");
        }
    }
    assert_eq!(most, 1);
    // Only the end markers hide, each behind the probe and holder near its own end of the line.
    assert!(hidden[2].is_empty() && hidden[3].is_empty() && hidden[4].is_empty());
    let (start_lo, start_hi) = span(&hidden[0]);
    let (end_lo, end_hi) = span(&hidden[1]);
    assert!(
        start_lo < -130.0 && start_hi < -80.0,
        "[{start_lo:.0}, {start_hi:.0}]"
    );
    assert!(end_lo > 80.0 && end_hi > 130.0, "[{end_lo:.0}, {end_hi:.0}]");
    // The README's example scene places two extra markers within the arm's shadow: there, two markers are
    // hidden at once for part of the sweep (the monitor's 4-of-5 rule then stops it).
    let (hidden, most) = hidden_along_the_line(Scenario::default());
    let counts: Vec<usize> = hidden.iter().map(Vec::len).collect();
    eprintln!("README example scene: at most {most} hidden at once; hidden samples per marker {counts:?}");
    assert_eq!(most, 2);
}
