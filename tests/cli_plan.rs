//! End to end: `marus plan` on a rendered Azure Kinect frame (PNG files + CAMERA.json written here),
//! PLAN.json parsed and compared with the renderer's ground truth in mm and degrees; and bad inputs
//! (missing files, an 8-bit depth PNG, mismatched sizes, invalid intrinsics, no markers) give a clear
//! error naming the file, never a panic. The scenes are drawn with seeds the pipeline's own tests do
//! not use.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::path::{Path, PathBuf};

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::images::image::{GrayImage, Luma};
use marus_pipeline::line::polyline;
use marus_pipeline::synthetic::random::{SceneRanges, SweepScene, random_sweep_scene};
use marus_pipeline::synthetic::{Rendered, Renderer, SensorModel};
use nalgebra::{Matrix3, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use support::marus_command;

struct Files {
    rgb: PathBuf,
    depth: PathBuf,
    ir: PathBuf,
    camera: PathBuf,
}

fn write_frame(dir: &Path, rendered: &Rendered, camera: &CameraIntrinsics) -> Files {
    let files = Files {
        rgb: dir.join("RGB.png"),
        depth: dir.join("DEPTH.png"),
        ir: dir.join("IR.png"),
        camera: dir.join("CAMERA.json"),
    };
    rendered.frame.save(&files.rgb, &files.depth, &files.ir).unwrap();
    std::fs::write(&files.camera, serde_json::to_string_pretty(camera).unwrap()).unwrap();
    files
}

fn scene(seed: u64, occluded: bool) -> (CameraIntrinsics, SweepScene, Rendered) {
    let camera = CameraIntrinsics::azure_kinect_720p();
    let ranges = SceneRanges {
        occluder_probability: if occluded { 1.0 } else { 0.0 },
        ..SceneRanges::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sweep = random_sweep_scene(&mut rng, &ranges, &camera);
    let rendered = Renderer::new(camera.clone()).render(&sweep.scene, &SensorModel::azure_kinect(), seed);
    (camera, sweep, rendered)
}

fn plan(files: &Files, output: &Path, extra: &[&str]) -> std::process::Output {
    marus_command()
        .arg("plan")
        .args(["--rgb", files.rgb.to_str().unwrap()])
        .args(["--depth", files.depth.to_str().unwrap()])
        .args(["--ir", files.ir.to_str().unwrap()])
        .args(["--intrinsics", files.camera.to_str().unwrap()])
        .args(["--output", output.to_str().unwrap()])
        .args(extra)
        .output()
        .unwrap()
}

fn point(value: &Value) -> Point3<f64> {
    let a: Vec<f64> = serde_json::from_value(value.clone()).unwrap();
    Point3::new(a[0], a[1], a[2])
}

fn check_plan(seed: u64, occluded: bool) {
    let dir = tempfile::tempdir().unwrap();
    let (camera, sweep, rendered) = scene(seed, occluded);
    let truth = &rendered.truth;
    let files = write_frame(dir.path(), &rendered, &camera);
    let output = dir.path().join("PLAN.json");
    let overlay = dir.path().join("overlay.png");
    let run = plan(
        &files,
        &output,
        &["--step", "2", "--overlay", overlay.to_str().unwrap()],
    );
    assert!(
        run.status.success(),
        "marus plan failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: Value = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();

    // Trajectory: distance of every point to the true centre line.
    let trajectory: Vec<Point3<f64>> = json["trajectory_camera_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(point)
        .collect();
    let errors = polyline::distance_stats(&trajectory, &truth.line_camera_mm);
    println!("seed {seed} (occluded {occluded}): trajectory error {errors} mm");
    assert!(errors.mean < 0.8 && errors.max < 4.0, "trajectory error {errors}");
    let ordered_from_start = (trajectory[0] - truth.line_camera_mm[0]).norm()
        < (trajectory[trajectory.len() - 1] - truth.line_camera_mm[0]).norm();

    // Markers, and which two end the line.
    let markers: Vec<Point3<f64>> = json["markers_camera_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(point)
        .collect();
    assert_eq!(markers.len(), truth.markers_camera_mm.len());
    for m in &markers {
        let e = truth
            .markers_camera_mm
            .iter()
            .map(|t| (t - m).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(e < 2.0, "marker centre error {e} mm");
    }
    let start = &markers[json["end_markers"]["start"].as_u64().unwrap() as usize];
    let end = &markers[json["end_markers"]["end"].as_u64().unwrap() as usize];
    let [first_marker, last_marker] = sweep.end_markers.map(|i| truth.markers_camera_mm[i]);
    let (expect_start, expect_end) = if ordered_from_start {
        (first_marker, last_marker)
    } else {
        (last_marker, first_marker)
    };
    assert!(
        (start - expect_start).norm() < 1.5 && (end - expect_end).norm() < 1.5,
        "end markers are the line's"
    );

    // Visible fraction.
    let visible = json["visible_fraction"].as_f64().unwrap();
    assert!(
        (visible - truth.visible_fraction).abs() < 0.08,
        "visible {visible} vs {}",
        truth.visible_fraction
    );

    // Poses: on the path, proper rotations, probe Z into the surface.
    let poses = json["poses"].as_array().unwrap();
    let in_gap = json["pose_in_gap"].as_array().unwrap();
    assert!(poses.len() >= 10);
    let mut tilt = Vec::new();
    for (pose, gap) in poses.iter().zip(in_gap) {
        let position = point(&pose["position_mm"]);
        let r: Vec<f64> = serde_json::from_value(pose["rotation"].clone()).unwrap();
        let rotation = Matrix3::from_row_slice(&r);
        assert!((rotation.transpose() * rotation - Matrix3::identity()).norm() < 1e-9);
        assert!((rotation.determinant() - 1.0).abs() < 1e-9);
        if gap.as_bool().unwrap() {
            continue;
        }
        let closest = polyline::closest(&position, &truth.line_camera_mm).unwrap();
        assert!(
            closest.distance < 2.0,
            "pose {position:?} is {} mm from the line",
            closest.distance
        );
        let probe_z: Vector3<f64> = rotation.column(2).into_owned();
        let inward = -truth.line_normals_camera[closest.segment].into_inner();
        tilt.push(probe_z.angle(&inward).to_degrees());
    }
    let tilt = polyline::ErrorStats::of(tilt);
    println!(
        "seed {seed}: probe axis vs true inward normal {tilt} deg, {} poses",
        poses.len()
    );
    // Next to a hidden stretch the planner's normal smoothing reaches across the gap, where the
    // surface turns under the probe: a looser worst case there.
    let worst_deg = if occluded { 15.0 } else { 10.0 };
    assert!(tilt.mean < 4.0 && tilt.max < worst_deg, "{tilt}");
    assert!(json["key_points_camera_mm"].is_array());
    assert!(overlay.exists(), "overlay written");
}

#[test]
fn plan_matches_the_rendered_truth() {
    check_plan(9_001, false);
}

#[test]
fn plan_with_the_probe_hiding_part_of_the_line() {
    check_plan(9_002, true);
}

fn expect_error(files: &Files, dir: &Path, needles: &[&str]) {
    let run = plan(files, &dir.join("PLAN.json"), &[]);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "must fail");
    assert!(!stderr.contains("panicked"), "no panic: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "error names {needle:?}: {stderr}");
    }
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let (camera, mut sweep, rendered) = scene(9_003, false);
    let files = write_frame(dir.path(), &rendered, &camera);

    // A missing file.
    let missing = Files {
        ir: dir.path().join("NO_IR.png"),
        ..write_frame(dir.path(), &rendered, &camera)
    };
    expect_error(&missing, dir.path(), &["NO_IR.png"]);

    // An 8-bit depth PNG.
    let depth8 = dir.path().join("DEPTH8.png");
    GrayImage::from_pixel(camera.width, camera.height, Luma([200]))
        .save(&depth8)
        .unwrap();
    expect_error(
        &Files {
            depth: depth8,
            ..write_frame(dir.path(), &rendered, &camera)
        },
        dir.path(),
        &["DEPTH8.png", "16-bit"],
    );

    // Images of another size than the intrinsics.
    let small = CameraIntrinsics {
        width: 640,
        height: 360,
        ..camera.clone()
    };
    let small_camera = dir.path().join("SMALL.json");
    std::fs::write(&small_camera, serde_json::to_string(&small).unwrap()).unwrap();
    expect_error(
        &Files {
            camera: small_camera,
            ..write_frame(dir.path(), &rendered, &camera)
        },
        dir.path(),
        &["RGB.png", "640x360"],
    );

    // Invalid intrinsics: a NaN (not JSON), a zero focal length, a missing field.
    let text = std::fs::read_to_string(&files.camera).unwrap();
    for (name, bad, needle) in [
        (
            "NAN.json",
            text.replace("\"fx\": 607.0", "\"fx\": NaN"),
            "NAN.json",
        ),
        ("ZERO.json", text.replace("\"fx\": 607.0", "\"fx\": 0.0"), "fx"),
        ("NOFY.json", text.replace("\"fy\": 606.6,", ""), "fy"),
    ] {
        assert_ne!(bad, text, "{name} differs");
        let path = dir.path().join(name);
        std::fs::write(&path, bad).unwrap();
        expect_error(
            &Files {
                camera: path,
                ..write_frame(dir.path(), &rendered, &camera)
            },
            dir.path(),
            &[needle],
        );
    }

    // No markers at all: the infrared image is named.
    sweep.scene.markers.clear();
    let bare = Renderer::new(camera.clone()).render(&sweep.scene, &SensorModel::azure_kinect(), 3);
    let bare_dir = tempfile::tempdir().unwrap();
    let bare_files = write_frame(bare_dir.path(), &bare, &camera);
    expect_error(&bare_files, bare_dir.path(), &["IR.png", "marker"]);
}
