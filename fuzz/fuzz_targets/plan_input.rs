//! `marus plan`'s inputs: the first line is `--step` (empty = not given), the rest CAMERA.json.
//! Entry points: `inputs::planning_params`, `inputs::parse_camera_json`; then, as the command does with
//! them, the camera model on pixels across the image and `plan_sweep` along a fixed path with the step.
//! (The full-image ray table of the vision stage is left out: its size is the image's, up to the
//! intrinsics' width x height cap, which the command's images bound.) Property: nothing panics.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use marus::inputs::{parse_camera_json, planning_params};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::planning::plan_sweep;
use nalgebra::{Point2, Point3, Vector2, Vector3};

mod common;

fn seeds() -> Vec<(String, Vec<u8>)> {
    let camera = |k: &CameraIntrinsics| serde_json::to_string_pretty(k).unwrap_or_default();
    vec![
        (
            "kinect.txt".into(),
            format!("\n{}", camera(&CameraIntrinsics::azure_kinect_720p())).into_bytes(),
        ),
        (
            "pinhole-step.txt".into(),
            format!(
                "5\n{}",
                camera(&CameraIntrinsics::pinhole(640, 480, 600.0, 600.0, 320.0, 240.0))
            )
            .into_bytes(),
        ),
    ]
}

fn exercise_camera(camera: &CameraIntrinsics) {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    for (u, v) in [
        (0.0, 0.0),
        (w - 1.0, 0.0),
        (0.0, h - 1.0),
        (w - 1.0, h - 1.0),
        (w / 2.0, h / 2.0),
    ] {
        let pixel = Point2::new(u, v);
        let _ = camera.contains(pixel);
        if let Some(p) = camera.deproject(pixel, 800.0) {
            let _ = camera.project(&p);
        }
        let _ = camera.ray(pixel);
        let distorted = camera.pixel_to_distorted(pixel);
        if let Some(n) = camera.undistort_normalized(distorted) {
            let _ = camera.distort_normalized(n);
        }
    }
    let _ = camera.distort_normalized(Vector2::new(0.3, -0.2));
    let _ = camera.coefficients();
    let _ = camera.mean_focal_px();
}

fuzz_target!(init: common::write_seeds_if_asked(seeds), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    let (step, camera_json) = text.split_once('\n').unwrap_or((text, ""));
    // clap parses `--step` with `str::parse::<f64>`, which accepts "inf" and "NaN".
    let step = if step.is_empty() { Ok(None) } else { step.trim().parse::<f64>().map(Some) };
    if let Ok(camera) = parse_camera_json(camera_json, Path::new("CAMERA.json")) {
        exercise_camera(&camera);
    }
    if let Ok(step) = step
        && let Ok(planning) = planning_params(step)
    {
        let path: Vec<Point3<f64>> = (0..=120).map(|i| Point3::new(f64::from(i), 0.0, 800.0)).collect();
        let normals = vec![Vector3::new(0.0, 0.0, -1.0); path.len()];
        let _ = plan_sweep(&path, &normals, &planning);
    }
});
