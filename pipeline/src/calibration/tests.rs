//! Measured accuracy of the hand-eye calibration on random synthetic set-ups: noise only, and
//! noise plus injected outliers (robust fit vs plain least squares), and the `ArUco` route.

use super::*;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn gaussian(rng: &mut ChaCha8Rng, sd: f64) -> f64 {
    Normal::new(0.0, sd).map_or(0.0, |normal| normal.sample(rng))
}

fn random_unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.norm() > 0.1 && v.norm() <= 1.0 {
            return v.normalize();
        }
    }
}

/// A camera about 800 mm above a workspace in front of the robot, looking down, with a random tilt.
fn random_base_from_camera(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
    let looking_down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let tilt = UnitQuaternion::from_scaled_axis(random_unit(rng) * rng.random_range(0.0..0.35));
    Isometry3::from_parts(
        Translation3::new(
            rng.random_range(450.0..750.0),
            rng.random_range(-150.0..150.0),
            rng.random_range(750.0..950.0),
        ),
        tilt * looking_down,
    )
}

/// The paper's set-up: chessboard intersections on two boards at different heights, touched with a
/// pointer; `count` points in a 300 x 200 mm area at z = 100 or 160 mm (base frame).
fn random_calibration_points(rng: &mut ChaCha8Rng, count: usize) -> Vec<Point3<f64>> {
    (0..count)
        .map(|i| {
            let z = if i % 2 == 0 { 100.0 } else { 160.0 };
            Point3::new(rng.random_range(450.0..750.0), rng.random_range(-100.0..100.0), z)
        })
        .collect()
}

struct Errors {
    rotation_deg: Vec<f64>,
    /// Mean error of mapping the workspace points with the estimate instead of the truth, mm.
    workspace_mm: Vec<f64>,
}

impl Errors {
    fn new() -> Self {
        Self {
            rotation_deg: Vec::new(),
            workspace_mm: Vec::new(),
        }
    }
    fn push(&mut self, estimate: &Isometry3<f64>, truth: &Isometry3<f64>, camera_points: &[Point3<f64>]) {
        self.rotation_deg
            .push(estimate.rotation.angle_to(&truth.rotation).to_degrees());
        let error: f64 = camera_points
            .iter()
            .map(|p| (estimate * p - truth * p).norm())
            .sum::<f64>()
            / camera_points.len() as f64;
        self.workspace_mm.push(error);
    }
}

/// Mean and sample standard deviation.
pub(crate) fn mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

#[test]
fn calibration_error_with_noise_and_outliers() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let trials = 200;
    let (mut clean, mut robust, mut plain) = (Errors::new(), Errors::new(), Errors::new());
    let mut outliers_found = 0;
    let mut outliers_injected = 0;
    let mut inliers_dropped = 0;
    let mut pair_count = 0;
    for _ in 0..trials {
        let truth = random_base_from_camera(&mut rng);
        let count = rng.random_range(8..=16);
        pair_count += count;
        let base_true = random_calibration_points(&mut rng, count);
        let camera_true: Vec<Point3<f64>> = base_true.iter().map(|p| truth.inverse() * p).collect();
        // Camera-side noise: 0.7 mm across, 1.5 mm along the viewing ray; pointer: 0.3 mm.
        let camera_noisy: Vec<Point3<f64>> = camera_true
            .iter()
            .map(|p| {
                let ray = p.coords.normalize();
                let across = (Vector3::new(
                    gaussian(&mut rng, 0.7),
                    gaussian(&mut rng, 0.7),
                    gaussian(&mut rng, 0.7),
                ))
                .cross(&ray);
                p + across + ray * gaussian(&mut rng, 1.5)
            })
            .collect();
        let base_noisy: Vec<Point3<f64>> = base_true
            .iter()
            .map(|p| {
                p + Vector3::new(
                    gaussian(&mut rng, 0.3),
                    gaussian(&mut rng, 0.3),
                    gaussian(&mut rng, 0.3),
                )
            })
            .collect();
        let fit =
            calibrate_hand_eye(&camera_noisy, &base_noisy, &RobustParams::default()).expect("clean fit");
        clean.push(&fit.base_from_camera, &truth, &camera_true);
        inliers_dropped += fit.excluded.len();

        // Two wrong pairs (a corner mis-numbered, the pointer slipped): 10-40 mm off.
        let mut base_outliers = base_noisy.clone();
        let bad = [0, count / 2];
        for &i in &bad {
            base_outliers[i] += random_unit(&mut rng) * rng.random_range(10.0..40.0);
        }
        outliers_injected += bad.len();
        let fit =
            calibrate_hand_eye(&camera_noisy, &base_outliers, &RobustParams::default()).expect("robust fit");
        outliers_found += bad.iter().filter(|i| fit.excluded.contains(i)).count();
        robust.push(&fit.base_from_camera, &truth, &camera_true);
        let ls = rigid::fit_rigid(&camera_noisy, &base_outliers, 4).expect("ls fit");
        plain.push(&ls, &truth, &camera_true);
    }
    let report = |name: &str, e: &Errors| {
        let (rm, rs) = mean_sd(&e.rotation_deg);
        let (wm, ws) = mean_sd(&e.workspace_mm);
        eprintln!("{name}: rotation {rm:.3} +- {rs:.3} deg, workspace {wm:.3} +- {ws:.3} mm");
        (rm, wm)
    };
    let (clean_rot, clean_mm) = report("noise only, robust fit", &clean);
    let (robust_rot, robust_mm) = report("2 outliers, robust fit", &robust);
    let (_, plain_mm) = report("2 outliers, plain least squares", &plain);
    eprintln!(
        "outliers found {outliers_found}/{outliers_injected}; good pairs dropped without outliers: {inliers_dropped} of {pair_count}"
    );
    // 8-16 points over 300 x 200 x 60 mm with 1.5 mm depth noise: the tilt is the weak part.
    assert!(clean_mm < 1.0 && clean_rot < 0.7, "{clean_mm} {clean_rot}");
    assert!(
        robust_mm < 1.25 * clean_mm && robust_rot < 1.25 * clean_rot,
        "{robust_mm} {robust_rot}"
    );
    assert!(inliers_dropped * 50 < pair_count, "{inliers_dropped}");
    assert!(plain_mm > 3.0 * robust_mm, "{plain_mm}");
    assert!(outliers_found as f64 >= 0.98 * outliers_injected as f64);
}

#[test]
fn aruco_route_follows_a_moving_camera() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let base_from_aruco_true = Isometry3::new(Vector3::new(300.0, -250.0, 0.0), Vector3::new(0.0, 0.0, 0.4));
    let base_from_camera_0 = random_base_from_camera(&mut rng);
    let camera_from_aruco_0 = base_from_camera_0.inverse() * base_from_aruco_true;
    let mut route = ArucoCalibration::from_first_calibration(base_from_camera_0, &camera_from_aruco_0);
    assert!(
        (route.base_from_aruco.translation.vector - base_from_aruco_true.translation.vector).norm() < 1e-9
    );
    // A small pose jitter (0.3 mm, 0.05 deg) is not a move.
    let jitter = Isometry3::new(Vector3::new(0.3, 0.0, 0.0), Vector3::new(0.0, 0.0009, 0.0));
    let update = route.update(&(camera_from_aruco_0 * jitter));
    assert!(!update.moved);
    assert!(route.base_from_camera == base_from_camera_0);
    // The camera is moved 120 mm and turned 15 degrees.
    let base_from_camera_1 =
        Isometry3::new(Vector3::new(120.0, 0.0, 0.0), Vector3::new(0.0, 0.26, 0.0)) * base_from_camera_0;
    let update = route.update(&(base_from_camera_1.inverse() * base_from_aruco_true));
    assert!(update.moved && update.shift_mm > 50.0, "{update:?}");
    let error_mm = (route.base_from_camera.translation.vector - base_from_camera_1.translation.vector).norm();
    let error_deg = route
        .base_from_camera
        .rotation
        .angle_to(&base_from_camera_1.rotation)
        .to_degrees();
    assert!(error_mm < 1e-9 && error_deg < 1e-9, "{error_mm} {error_deg}");
}

#[test]
fn bad_pairs_are_errors() {
    let p = |x: f64, y: f64, z: f64| Point3::new(x, y, z);
    let square = [
        p(0.0, 0.0, 0.0),
        p(100.0, 0.0, 0.0),
        p(0.0, 100.0, 0.0),
        p(100.0, 100.0, 10.0),
    ];
    let params = RobustParams::default();
    assert!(matches!(
        calibrate_hand_eye(&square[..3], &square[..3], &params),
        Err(RobustFitError::Rigid(RigidFitError::TooFewPoints {
            found: 3,
            needed: 4
        }))
    ));
    let line = [
        p(0.0, 0.0, 0.0),
        p(10.0, 0.0, 0.0),
        p(20.0, 0.0, 0.0),
        p(30.0, 0.0, 0.0),
    ];
    assert!(matches!(
        calibrate_hand_eye(&line, &line, &params),
        Err(RobustFitError::Rigid(RigidFitError::Collinear { .. }))
    ));
    // Four pairs with one wrong: a 3-pair fit has no redundancy, so the rejection would leave 3.
    let mut wrong = square;
    wrong[3].x += 50.0;
    assert!(matches!(
        calibrate_hand_eye(&square, &wrong, &params),
        Err(RobustFitError::TooFewInliers { .. })
    ));
}
