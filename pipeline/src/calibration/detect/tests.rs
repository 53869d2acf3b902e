//! Chessboard and `ArUco` images rendered with a known pose ([`super::synthetic`]):
//! detected corners against their true projections (px), recovered poses (mm, degrees), the
//! distortion order given to `OpenCV`, and the `ArUco` route end to end.

use super::synthetic::{aruco_texture, chessboard_texture, render_plane};
use super::*;
use crate::calibration::ArucoCalibration;
use nalgebra::Vector2;

fn intrinsics() -> CameraIntrinsics {
    CameraIntrinsics {
        width: 1280,
        height: 720,
        fx: 900.0,
        fy: 900.0,
        cx: 639.5,
        cy: 359.5,
        distortion_model: DistortionModel::RationalPolynomial,
        distortion: vec![0.0; 8],
    }
}

fn project(k: &CameraIntrinsics, p: &Point3<f64>) -> Point2<f64> {
    Point2::new(k.fx * p.x / p.z + k.cx, k.fy * p.y / p.z + k.cy)
}

fn pose(x: f64, y: f64, z: f64, rx_deg: f64, ry_deg: f64, rz_deg: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_euler_angles(rx_deg.to_radians(), ry_deg.to_radians(), rz_deg.to_radians());
    Isometry3::from_parts(Translation3::new(x, y, z), r)
}

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation).to_degrees(),
    )
}

#[test]
fn chessboard_corners_and_pose_are_recovered() {
    let k = intrinsics();
    let pattern = ChessboardPattern {
        columns: 9,
        rows: 6,
        square_mm: 25.0,
    };
    let mut worst_px: f64 = 0.0;
    let mut worst_pose: (f64, f64) = (0.0, 0.0);
    for truth in [
        pose(-90.0, -60.0, 650.0, 20.0, -10.0, 5.0),
        pose(-120.0, -40.0, 800.0, -25.0, 15.0, -8.0),
    ] {
        let image = render_plane(&k, &truth, 128.0, chessboard_texture(pattern));
        let corners = detect_chessboard(&image, &pattern).expect("chessboard found");
        let expected: Vec<Point2<f64>> = pattern
            .corners_board_mm()
            .iter()
            .map(|p| project(&k, &(truth * p)))
            .collect();
        for (found, want) in corners.iter().zip(&expected) {
            worst_px = worst_px.max((found - want).norm());
        }
        let camera_from_board = chessboard_pose(&corners, &pattern, &k).expect("pose");
        let (mm, deg) = pose_error(&camera_from_board, &truth);
        worst_pose = (worst_pose.0.max(mm), worst_pose.1.max(deg));
    }
    eprintln!(
        "chessboard: worst corner error {worst_px:.3} px, pose error {:.3} mm / {:.3} deg",
        worst_pose.0, worst_pose.1
    );
    assert!(worst_px < 0.25, "{worst_px}");
    assert!(worst_pose.0 < 1.0 && worst_pose.1 < 0.2, "{worst_pose:?}");
}

#[test]
fn a_missing_chessboard_is_an_error() {
    let k = intrinsics();
    let blank = GrayImage::from_pixel(k.width, k.height, image::Luma([128]));
    let pattern = ChessboardPattern {
        columns: 9,
        rows: 6,
        square_mm: 25.0,
    };
    assert!(matches!(
        detect_chessboard(&blank, &pattern),
        Err(DetectError::NoChessboard { .. })
    ));
    let bad = ChessboardPattern {
        columns: 1,
        rows: 6,
        square_mm: 25.0,
    };
    assert!(matches!(
        detect_chessboard(&blank, &bad),
        Err(DetectError::Invalid { .. })
    ));
}

#[test]
fn distortion_coefficients_reach_opencv_in_order() {
    // Points projected with the rational model by hand; solvePnP must undo exactly this model.
    let mut k = intrinsics();
    k.distortion = vec![0.12, -0.05, 0.001, -0.002, 0.01, 0.05, -0.01, 0.003];
    let d = &k.distortion;
    let truth = pose(-50.0, 20.0, 700.0, 10.0, 20.0, 30.0);
    let board = ChessboardPattern {
        columns: 7,
        rows: 5,
        square_mm: 30.0,
    }
    .corners_board_mm();
    let image: Vec<Point2<f64>> = board
        .iter()
        .map(|p| {
            let c = truth * p;
            let n = Vector2::new(c.x / c.z, c.y / c.z);
            let r2 = n.norm_squared();
            let radial = (1.0 + d[0] * r2 + d[1] * r2 * r2 + d[4] * r2 * r2 * r2)
                / (1.0 + d[5] * r2 + d[6] * r2 * r2 + d[7] * r2 * r2 * r2);
            let x = n.x * radial + 2.0 * d[2] * n.x * n.y + d[3] * (r2 + 2.0 * n.x * n.x);
            let y = n.y * radial + d[2] * (r2 + 2.0 * n.y * n.y) + 2.0 * d[3] * n.x * n.y;
            Point2::new(k.fx * x + k.cx, k.fy * y + k.cy)
        })
        .collect();
    let found = solve_pose(&board, &image, &k, calib3d::SOLVEPNP_ITERATIVE).expect("pose");
    let (mm, deg) = pose_error(&found, &truth);
    assert!(mm < 0.05 && deg < 0.01, "{mm} {deg}");
}

#[test]
fn aruco_marker_is_detected_and_the_camera_tracked() {
    let k = intrinsics();
    let side_mm = 80.0;
    let (cells, bits) = ArucoDictionary::Dict4x4_50.marker_cells(7).expect("marker bits");
    assert_eq!(cells, 6);
    // The marker fixed to the base; two camera poses (the camera is moved between them).
    let base_from_aruco = pose(400.0, -200.0, 0.0, 0.0, 0.0, 30.0);
    let base_from_camera_0 = pose(380.0, -150.0, 550.0, 180.0, 0.0, 0.0);
    let base_from_camera_1 = pose(330.0, -120.0, 600.0, 170.0, 12.0, 20.0);
    let mut route: Option<ArucoCalibration> = None;
    for (i, base_from_camera) in [base_from_camera_0, base_from_camera_1].iter().enumerate() {
        let camera_from_aruco = base_from_camera.inverse() * base_from_aruco;
        let image = render_plane(
            &k,
            &camera_from_aruco,
            128.0,
            aruco_texture(cells, bits.clone(), side_mm),
        );
        let detections = detect_aruco(&image, ArucoDictionary::Dict4x4_50).expect("detection ran");
        assert_eq!(detections.len(), 1);
        assert_eq!(detections[0].id, 7);
        let h = side_mm / 2.0;
        let truth_corners = [
            Point3::new(-h, h, 0.0),
            Point3::new(h, h, 0.0),
            Point3::new(h, -h, 0.0),
            Point3::new(-h, -h, 0.0),
        ];
        let worst_px = detections[0]
            .corners_px
            .iter()
            .zip(&truth_corners)
            .map(|(f, t)| (f - project(&k, &(camera_from_aruco * t))).norm())
            .fold(0.0, f64::max);
        let estimate = aruco_pose(&detections[0], side_mm, &k).expect("marker pose");
        let (mm, deg) = pose_error(&estimate, &camera_from_aruco);
        eprintln!(
            "aruco view {i}: worst corner error {worst_px:.3} px, pose error {mm:.3} mm / {deg:.3} deg"
        );
        // A marker corner is an L (not a saddle like a chessboard corner): cornerSubPix is biased by
        // a few tenths of a pixel there.
        assert!(worst_px < 0.5, "{worst_px}");
        assert!(mm < 2.0 && deg < 1.0, "{mm} {deg}");
        match &mut route {
            None => {
                route = Some(ArucoCalibration::from_first_calibration(
                    *base_from_camera,
                    &estimate,
                ));
            }
            Some(r) => {
                let update = r.update(&estimate);
                assert!(update.moved);
                let (mm, deg) = pose_error(&r.base_from_camera, base_from_camera);
                eprintln!("aruco route: base_from_camera after the move off by {mm:.3} mm / {deg:.3} deg");
                assert!(mm < 4.0 && deg < 1.5, "{mm} {deg}");
            }
        }
    }
}
