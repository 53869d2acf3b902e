//! End-to-end tests of `marus register`: the binary on marker files written here (a known motion with
//! Kinect-like noise, a slipped marker, the paper method) and on bad input (clear errors, no panic).
#![allow(clippy::unwrap_used)]

mod support;

use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};
use serde_json::{Value, json};
use support::{isometry, marus, points_json};

fn register(dir: &Path, input: &Value) -> (std::process::Output, Option<Value>) {
    let input_path = dir.join("markers.json");
    let output_path = dir.join("result.json");
    std::fs::write(&input_path, input.to_string()).unwrap();
    let _ = std::fs::remove_file(&output_path);
    let out = marus(&[
        "register",
        "--input",
        input_path.to_str().unwrap(),
        "--output",
        output_path.to_str().unwrap(),
    ]);
    let result = std::fs::read_to_string(&output_path)
        .ok()
        .map(|t| serde_json::from_str(&t).unwrap());
    (out, result)
}

/// Five markers on an object about 800 mm in front of the camera, and a motion of 120 mm / 25 degrees.
fn scene() -> (Vec<Point3<f64>>, Isometry3<f64>) {
    let markers = vec![
        Point3::new(-160.0, -4.0, 805.0),
        Point3::new(165.0, 6.0, 798.0),
        Point3::new(-60.0, 45.0, 802.0),
        Point3::new(30.0, -42.0, 799.0),
        Point3::new(100.0, 38.0, 801.0),
    ];
    let pivot = Vector3::new(0.0, 0.0, 800.0);
    let rotation = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 25f64.to_radians());
    let motion = Isometry3::from_parts(
        (pivot - rotation * pivot + Vector3::new(120.0, 0.0, 0.0)).into(),
        rotation,
    );
    (markers, motion)
}

/// Deterministic pseudo-noise (a fixed pattern of about 0.3 mm), so the test needs no generator.
fn jitter(i: usize) -> Vector3<f64> {
    let t = i as f64;
    Vector3::new((1.7 * t).sin(), (2.3 * t + 1.0).sin(), (3.1 * t + 2.0).sin()) * 0.3
}

#[test]
fn a_known_motion_is_recovered_and_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let (markers, motion) = scene();
    let after: Vec<Point3<f64>> = markers
        .iter()
        .enumerate()
        .map(|(i, m)| motion * m + jitter(i))
        .collect();
    let before: Vec<Point3<f64>> = markers
        .iter()
        .enumerate()
        .map(|(i, m)| m + jitter(i + 10))
        .collect();
    let path: Vec<Point3<f64>> = (0..=30)
        .map(|k| Point3::new(-150.0 + 10.0 * f64::from(k), 0.0, 800.0))
        .collect();
    let (out, result) = register(
        dir.path(),
        &json!({
            "before_mm": points_json(&before),
            "after_mm": points_json(&after),
            "path_mm": points_json(&path),
        }),
    );
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result = result.unwrap();
    assert_eq!(result["decision"], "resume");
    assert_eq!(result["excluded_markers"], json!([]));
    assert_eq!(result["expected_error_over"], "path");
    let estimate = isometry(&result, "after_from_before");
    let worst = path
        .iter()
        .map(|p| (estimate * p - motion * p).norm())
        .fold(0.0, f64::max);
    assert!(worst < 1.0, "path error {worst} mm");
    let e_mc = result["e_mc_mm"].as_f64().unwrap();
    assert!(e_mc > 0.0 && e_mc < 2.0, "{e_mc}");
    let expected = result["expected_path_error_mm"].as_f64().unwrap();
    assert!(expected > 0.1 && expected < 3.0, "{expected}");
    assert!(result["e_mc_paper_mm"].as_f64().unwrap() < 3.0);
}

#[test]
fn a_slipped_marker_is_excluded_and_the_paper_method_is_available() {
    let dir = tempfile::tempdir().unwrap();
    let (markers, motion) = scene();
    let mut after: Vec<Point3<f64>> = markers.iter().map(|m| motion * m).collect();
    after[2] += Vector3::new(9.0, -8.0, 0.0);
    let input =
        json!({"before_mm": points_json(&markers), "after_mm": points_json(&after), "frames_averaged": 30});
    let (out, result) = register(dir.path(), &input);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result = result.unwrap();
    assert_eq!(result["excluded_markers"], json!([2]));
    assert_eq!(result["decision"], "resume");
    assert_eq!(result["expected_error_over"], "markers");
    let estimate = isometry(&result, "after_from_before");
    assert!((estimate * markers[0] - motion * markers[0]).norm() < 1e-6);

    let mut paper = input.clone();
    paper["method"] = json!("paper");
    let (out, result) = register(dir.path(), &paper);
    assert!(out.status.success());
    let result = result.unwrap();
    assert_eq!(result["method"], "paper");
    assert_eq!(result["excluded_markers"], json!([]));
    // The paper fits markers 0-3, slipped marker 2 included: its transform is off at marker 0.
    assert!((isometry(&result, "after_from_before") * markers[0] - motion * markers[0]).norm() > 2.0);
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let (markers, _) = scene();
    let cases: Vec<(Value, &str)> = vec![
        (
            json!({"before_mm": points_json(&markers[..3]), "after_mm": points_json(&markers[..3])}),
            "at least 4",
        ),
        (
            json!({"before_mm": points_json(&markers), "after_mm": points_json(&markers[..4])}),
            "same markers",
        ),
        (
            json!({"before_mm": [[0,0,800],[10,0,800],[20,0,800],[30,0,800]], "after_mm": [[0,0,800],[10,0,800],[20,0,800],[30,0,800]]}),
            "collinear",
        ),
        (json!({"before_mm": points_json(&markers)}), "after_mm"),
        (
            json!({"before_mm": points_json(&markers), "after_mm": points_json(&markers), "frames": 3}),
            "unknown field",
        ),
        (
            json!({
                "before_mm": points_json(&markers),
                "after_mm": points_json(&markers),
                "marker_sd_mm": [0.0, 1.0],
            }),
            "marker_sd_mm",
        ),
    ];
    for (input, message) in cases {
        let (out, result) = register(dir.path(), &input);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && result.is_none(), "{input}");
        assert!(
            stderr.contains(message) && !stderr.contains("panicked"),
            "{input}: {stderr}"
        );
    }
    // NaN cannot be written in JSON; a non-number is a parse error naming the file.
    let path = dir.path().join("nan.json");
    std::fs::write(&path, r#"{"before_mm": [[NaN, 0, 0]], "after_mm": []}"#).unwrap();
    let out = marus(&[
        "register",
        "--input",
        path.to_str().unwrap(),
        "--output",
        "/dev/null",
    ]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("nan.json"));
    let out = marus(&[
        "register",
        "--input",
        "/nonexistent/markers.json",
        "--output",
        "/dev/null",
    ]);
    assert!(
        !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("cannot read the marker file")
    );
}
