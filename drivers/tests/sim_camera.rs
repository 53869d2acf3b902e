//! The simulated camera: the drawn line lands where the truth projects, the probe and arm hide part
//! of it, depth is where the surface is.
#![allow(clippy::unwrap_used, missing_docs)]
// Parsed decimal literals and frame times on the 1/600 s lattice compare exactly.
#![allow(clippy::float_cmp)]

mod sim_support;

use marus_drivers::RgbdCamera;
use marus_drivers::sim::Scenario;
use nalgebra::{Point2, Point3, Vector3};
use sim_support::{down_at, run_command, twin, twin_with_home};

fn redness(rgb: &image::RgbImage, x: u32, y: u32) -> f64 {
    let p = rgb.get_pixel(x, y).0;
    f64::from(p[0]) - 0.5 * (f64::from(p[1]) + f64::from(p[2]))
}

/// Column of the line's truth polyline (pixels) at image row `row`, if it crosses it.
fn truth_column_at(pixels: &[Point2<f64>], row: f64) -> Option<f64> {
    pixels.windows(2).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        ((a.y - row) * (b.y - row) <= 0.0 && (b.y - a.y).abs() > 1e-9)
            .then(|| a.x + (b.x - a.x) * (row - a.y) / (b.y - a.y))
    })
}

#[test]
fn the_rendered_line_lands_where_the_truth_projects() {
    let mut devices = twin(Scenario::default());
    let (frame, truth) = devices.camera.poll_with_truth().unwrap();
    assert_eq!(frame.time_s, 0.0);
    let intrinsics = devices.camera.intrinsics().unwrap();
    let camera_from_base = devices.handle.base_from_camera().inverse();
    // Our truth, projected with the pipeline's camera model, agrees with the renderer's truth.
    let line_base = devices.handle.line_base_mm(0.0, 0.5);
    let projected: Vec<Point2<f64>> = line_base
        .iter()
        .map(|p| intrinsics.project(&(camera_from_base * p)).unwrap())
        .collect();
    assert_eq!(projected.len(), truth.line_pixels.len());
    for (a, b) in projected.iter().zip(&truth.line_pixels) {
        assert!((a - b).norm() < 1e-6);
    }
    assert!(
        truth.visible_fraction > 0.999,
        "nothing hides the line with the probe at home"
    );
    // Row by row, the centroid of the red ink is within half a pixel of the projected centre line.
    let rgb = &frame.value.rgb;
    let (first, last) = (
        projected[0].y.min(projected[projected.len() - 1].y),
        projected[0].y.max(projected[projected.len() - 1].y),
    );
    let mut errors = Vec::new();
    for row in (first.ceil() as u32 + 3)..(last.floor() as u32 - 3) {
        let Some(column) = truth_column_at(&projected, f64::from(row)) else {
            continue;
        };
        let (mut weighted, mut total) = (0.0, 0.0);
        for x in (column.round() as u32 - 12)..=(column.round() as u32 + 12) {
            let r = redness(rgb, x, row);
            if r > 60.0 {
                weighted += r * f64::from(x);
                total += r;
            }
        }
        assert!(total > 0.0, "no ink on row {row}");
        errors.push((weighted / total - column).abs());
    }
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    let max = errors.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "ink centre vs truth over {} rows: mean {mean:.3} px, max {max:.3} px",
        errors.len()
    );
    assert!(errors.len() > 250, "{} rows checked", errors.len());
    assert!(
        mean < 0.35 && max < 1.5,
        "ink centre vs truth: mean {mean:.3} px, max {max:.3} px"
    );
    // Depth at the middle of the top (between line and marker) is the 650 mm to the camera.
    let middle = intrinsics
        .project(&(camera_from_base * devices.handle.base_from_object(0.0) * Point3::new(10.0, -25.0, 0.0)))
        .unwrap();
    let mut depths: Vec<f64> = Vec::new();
    for dy in -3..=3 {
        for dx in -3..=3 {
            let d = frame
                .value
                .depth
                .get_pixel(
                    (middle.x.round() as i64 + dx) as u32,
                    (middle.y.round() as i64 + dy) as u32,
                )
                .0[0];
            if d > 0 {
                depths.push(f64::from(d));
            }
        }
    }
    let mean_depth = depths.iter().sum::<f64>() / depths.len() as f64;
    eprintln!("depth at the top: {mean_depth:.2} mm over {} px", depths.len());
    assert!(
        depths.len() > 40 && (mean_depth - 650.0).abs() < 1.0,
        "depth {mean_depth:.2} mm over {} px",
        depths.len()
    );
}

#[test]
fn the_probe_and_arm_hide_part_of_the_line() {
    let scenario = Scenario::default();
    let base_from_object = scenario.base_from_object_initial();
    let on_line = base_from_object * Point3::new(0.0, 0.0, 0.0);
    let mut devices = twin_with_home(scenario, down_at(on_line + Vector3::new(0.0, 0.0, 10.0)));
    run_command(&mut devices, down_at(on_line), Some(5.0), 30.0, 1.0);
    let (frame, truth) = devices.camera.poll_with_truth().unwrap();
    assert!((frame.time_s - 1.0).abs() < 1e-9);
    let hidden = truth.line_visible.iter().filter(|v| !**v).count();
    let fraction_hidden = hidden as f64 / truth.line_visible.len() as f64;
    assert!(
        fraction_hidden > 0.1 && fraction_hidden < 0.5,
        "{:.1} % hidden",
        100.0 * fraction_hidden
    );
    eprintln!("occlusion: {:.1} % of the line hidden", 100.0 * fraction_hidden);
    let rgb = &frame.value.rgb;
    let red_at = |p: &Point2<f64>| redness(rgb, p.x.round() as u32, p.y.round() as u32) > 60.0;
    let (mut hidden_but_red, mut visible_and_red, mut visible) = (0, 0, 0);
    let seen = &truth.line_visible;
    for (k, p) in truth.line_pixels.iter().enumerate() {
        // Points within 2 mm of the border between hidden and seen may share a pixel with visible ink.
        let near_border = seen[k.saturating_sub(4)..(k + 5).min(seen.len())]
            .iter()
            .any(|v| *v != seen[k]);
        if near_border {
            continue;
        }
        if seen[k] {
            visible += 1;
            visible_and_red += usize::from(red_at(p));
        } else {
            hidden_but_red += usize::from(red_at(p));
        }
    }
    assert_eq!(hidden_but_red, 0, "hidden line points show ink");
    assert!(
        visible_and_red as f64 > 0.97 * visible as f64,
        "{visible_and_red} of {visible} visible points red"
    );
    // The camera polls only new ticks.
    assert!(devices.camera.poll().unwrap().is_none());
}
