//! End-to-end tests of `marus calibrate`: paired points with noise and outliers, bad input, and (with the
//! `opencv` feature) chessboard and `ArUco` images rendered with a known camera pose.
#![allow(clippy::unwrap_used)]

mod support;

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use support::{isometry, marus, points_json};

/// A camera 850 mm above the table, looking down with a small tilt.
fn base_from_camera() -> Isometry3<f64> {
    let down = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.12, 1.4);
    Isometry3::from_parts(Translation3::new(600.0, 20.0, 850.0), down)
}

fn calibrate(dir: &Path, pairs: &Value) -> (std::process::Output, Option<Value>) {
    let input = dir.join("pairs.json");
    let output = dir.join("calib.json");
    std::fs::write(&input, pairs.to_string()).unwrap();
    let _ = std::fs::remove_file(&output);
    let out = marus(&[
        "calibrate",
        "--pairs",
        input.to_str().unwrap(),
        "--output",
        output.to_str().unwrap(),
    ]);
    (
        out,
        std::fs::read_to_string(&output)
            .ok()
            .map(|t| serde_json::from_str(&t).unwrap()),
    )
}

#[test]
fn pairs_with_noise_and_an_outlier() {
    let dir = tempfile::tempdir().unwrap();
    let truth = base_from_camera();
    // Two chessboards at different heights (the paper's eight intersections), twelve points.
    let base: Vec<Point3<f64>> = (0..12)
        .map(|i| {
            let t = f64::from(i);
            Point3::new(
                480.0 + 22.0 * t,
                -90.0 + 37.0 * (t * 1.3).sin() + 8.0 * t,
                if i % 2 == 0 { 100.0 } else { 160.0 },
            )
        })
        .collect();
    let camera: Vec<Point3<f64>> = base
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let t = i as f64;
            truth.inverse() * p + Vector3::new((2.1 * t).sin(), (1.3 * t + 0.5).cos(), (0.7 * t).sin()) * 0.5
        })
        .collect();
    let mut base_with_outlier = base.clone();
    base_with_outlier[7] += Vector3::new(18.0, -10.0, 6.0);
    let (out, result) = calibrate(
        dir.path(),
        &json!({"camera_mm": points_json(&camera), "base_mm": points_json(&base_with_outlier)}),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result = result.unwrap();
    assert_eq!(result["excluded"], json!([7]));
    assert_eq!(result["residuals_mm"].as_array().unwrap().len(), 12);
    let estimate = isometry(&result, "base_from_camera");
    let worst = base
        .iter()
        .map(|p| (estimate * (truth.inverse() * p) - p).norm())
        .fold(0.0, f64::max);
    let rotation_deg = estimate.rotation.angle_to(&truth.rotation).to_degrees();
    assert!(
        worst < 1.0 && rotation_deg < 0.3,
        "{worst} mm, {rotation_deg} deg"
    );
    assert!(result["rms_mm"].as_f64().unwrap() < 1.2);
}

#[test]
fn bad_pairs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let four = json!([[0, 0, 800], [100, 0, 800], [0, 100, 800], [100, 100, 790]]);
    let cases: Vec<(Value, &str)> = vec![
        (
            json!({"camera_mm": [[0, 0, 800], [100, 0, 800], [0, 100, 800]], "base_mm": [[0, 0, 0], [1, 0, 0], [0, 1, 0]]}),
            "at least 4",
        ),
        (
            json!({"camera_mm": four, "base_mm": [[0, 0, 0]]}),
            "paired one to one",
        ),
        (
            json!({"camera_mm": [[0, 0, 800], [10, 0, 800], [20, 0, 800], [30, 0, 800]], "base_mm": four}),
            "collinear",
        ),
        (json!({"camera_mm": four}), "base_mm"),
    ];
    for (input, message) in cases {
        let (out, result) = calibrate(dir.path(), &input);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && result.is_none(), "{input}");
        assert!(
            stderr.contains(message) && !stderr.contains("panicked"),
            "{input}: {stderr}"
        );
    }
    let out = marus(&[
        "calibrate",
        "--output",
        dir.path().join("x.json").to_str().unwrap(),
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--pairs"));
    let out = marus(&[
        "calibrate",
        "--pairs",
        "/nonexistent/pairs.json",
        "--output",
        "/dev/null",
    ]);
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("cannot read the pairs file")
    );
}

#[cfg(feature = "opencv")]
mod with_opencv {
    use super::*;
    use marus_pipeline::CameraIntrinsics;
    use marus_pipeline::calibration::detect::ArucoDictionary;
    use marus_pipeline::calibration::detect::synthetic::{aruco_texture, chessboard_texture, render_plane};
    use marus_pipeline::calibration::detect::{ChessboardPattern, detect_chessboard};

    fn intrinsics() -> CameraIntrinsics {
        CameraIntrinsics::pinhole(1280, 720, 900.0, 900.0, 639.5, 359.5)
    }

    #[test]
    fn chessboard_images_and_an_aruco_marker() {
        let dir = tempfile::tempdir().unwrap();
        let k = intrinsics();
        let truth = base_from_camera();
        let pattern = ChessboardPattern {
            columns: 9,
            rows: 6,
            square_mm: 25.0,
        };
        // Two boards at different heights, lying on the table (board z up in the base frame, y flipped).
        let boards = [
            Isometry3::from_parts(
                Translation3::new(520.0, -60.0, 100.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1),
            ),
            Isometry3::from_parts(
                Translation3::new(600.0, 30.0, 160.0),
                UnitQuaternion::from_euler_angles(0.05, 0.0, -0.2),
            ),
        ];
        let mut views = Vec::new();
        let mut images = Vec::new();
        for (i, base_from_board) in boards.iter().enumerate() {
            let camera_from_board = truth.inverse() * base_from_board;
            let image = render_plane(&k, &camera_from_board, 128.0, chessboard_texture(pattern));
            let path = dir.path().join(format!("board{i}.png"));
            image.save(&path).unwrap();
            images.push(path.to_str().unwrap().to_owned());
            // The corners touched with the pointer: the four outer ones, by the index the operator reads
            // off the image (corner 0 nearer its top-left), matched here to the true board corners.
            let corners = pattern.corners_board_mm();
            let detected = detect_chessboard(&image, &pattern).unwrap();
            let project = |p: &Point3<f64>| {
                let c = camera_from_board * p;
                nalgebra::Point2::new(k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy)
            };
            let touched = [0usize, 8, 45, 53];
            let base_mm: Vec<Point3<f64>> = touched
                .iter()
                .map(|&label| {
                    let nearest = corners
                        .iter()
                        .min_by(|a, b| {
                            (project(a) - detected[label])
                                .norm()
                                .total_cmp(&(project(b) - detected[label]).norm())
                        })
                        .unwrap();
                    base_from_board * nearest
                })
                .collect();
            views.push(json!({"corners": touched, "base_mm": points_json(&base_mm)}));
        }
        let board_path = dir.path().join("board.json");
        std::fs::write(
            &board_path,
            json!({"columns": 9, "rows": 6, "square_mm": 25.0, "views": views}).to_string(),
        )
        .unwrap();
        let camera_path = dir.path().join("camera.json");
        std::fs::write(&camera_path, serde_json::to_string(&k).unwrap()).unwrap();
        // The ArUco marker fixed to the base.
        let base_from_aruco = Isometry3::from_parts(
            Translation3::new(420.0, 150.0, 20.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5),
        );
        let (cells, bits) = ArucoDictionary::Dict4x4_50.marker_cells(3).unwrap();
        let aruco_image = render_plane(
            &k,
            &(truth.inverse() * base_from_aruco),
            128.0,
            aruco_texture(cells, bits, 80.0),
        );
        let aruco_path = dir.path().join("aruco.png");
        aruco_image.save(&aruco_path).unwrap();

        let output = dir.path().join("calib.json");
        let mut args = vec!["calibrate", "--chessboard"];
        args.extend(images.iter().map(String::as_str));
        args.extend([
            "--intrinsics",
            camera_path.to_str().unwrap(),
            "--board-base",
            board_path.to_str().unwrap(),
            "--aruco",
            aruco_path.to_str().unwrap(),
            "--aruco-side-mm",
            "80",
            "--output",
            output.to_str().unwrap(),
        ]);
        let out = marus(&args);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let result: Value = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
        assert_eq!(result["pair_count"], 8);
        let estimate = isometry(&result, "base_from_camera");
        let at_boards = boards
            .iter()
            .map(|b| {
                let centre = Point3::from(b.translation.vector);
                (estimate * (truth.inverse() * centre) - centre).norm()
            })
            .fold(0.0, f64::max);
        let rotation_deg = estimate.rotation.angle_to(&truth.rotation).to_degrees();
        eprintln!("chessboard calibration: {at_boards:.3} mm at the boards, {rotation_deg:.3} deg");
        assert!(
            at_boards < 1.0 && rotation_deg < 0.3,
            "{at_boards} {rotation_deg}"
        );
        let aruco = isometry(&result, "base_from_aruco");
        let aruco_mm = (aruco.translation.vector - base_from_aruco.translation.vector).norm();
        assert!(aruco_mm < 3.0, "{aruco_mm}");

        // A view count that does not match the images is a clear error.
        let out = marus(&[
            "calibrate",
            "--chessboard",
            &images[0],
            "--intrinsics",
            camera_path.to_str().unwrap(),
            "--board-base",
            board_path.to_str().unwrap(),
            "--output",
            output.to_str().unwrap(),
        ]);
        assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("one view per image"));
    }
}
