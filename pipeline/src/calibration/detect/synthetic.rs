//! Synthetic camera images of textured planes with a known pose (pinhole, 4 x 4 supersampling):
//! chessboards and `ArUco` markers, for the detection tests here and the CLI's end-to-end tests.

use image::GrayImage;
use nalgebra::{Isometry3, Vector3};

use super::ChessboardPattern;
use crate::camera::CameraIntrinsics;

/// Renders the plane z = 0 of `camera_from_plane`, textured by `texture(x_mm, y_mm)` (grey level), as
/// a distortion-free pinhole camera `k` sees it; pixels whose ray misses the plane get `background`.
pub fn render_plane(
    k: &CameraIntrinsics,
    camera_from_plane: &Isometry3<f64>,
    background: f64,
    texture: impl Fn(f64, f64) -> f64,
) -> GrayImage {
    let plane_from_camera = camera_from_plane.inverse();
    let origin = plane_from_camera.translation.vector;
    let samples = 4;
    GrayImage::from_fn(k.width, k.height, |u, v| {
        let mut sum = 0.0;
        for i in 0..samples {
            for j in 0..samples {
                let su = f64::from(u) + (f64::from(i) + 0.5) / f64::from(samples) - 0.5;
                let sv = f64::from(v) + (f64::from(j) + 0.5) / f64::from(samples) - 0.5;
                let ray =
                    plane_from_camera.rotation * Vector3::new((su - k.cx) / k.fx, (sv - k.cy) / k.fy, 1.0);
                let t = -origin.z / ray.z;
                sum += if t > 0.0 {
                    let p = origin + ray * t;
                    texture(p.x, p.y)
                } else {
                    background
                };
            }
        }
        image::Luma([(sum / f64::from(samples * samples)).round().clamp(0.0, 255.0) as u8])
    })
}

/// A chessboard of `pattern` (inner corner (c, r) at (c, r) squares), with a one-square white margin,
/// on grey 128.
pub fn chessboard_texture(pattern: ChessboardPattern) -> impl Fn(f64, f64) -> f64 {
    move |x, y| {
        let s = pattern.square_mm;
        let (cols, rows) = (f64::from(pattern.columns), f64::from(pattern.rows));
        // (columns + 1) x (rows + 1) squares, then a white margin of one square.
        if x < -2.0 * s || y < -2.0 * s || x > (cols + 1.0) * s || y > (rows + 1.0) * s {
            return 128.0;
        }
        if x < -s || y < -s || x > cols * s || y > rows * s {
            return 220.0;
        }
        let parity = ((x / s).floor() + (y / s).floor()).rem_euclid(2.0);
        if parity < 0.5 { 30.0 } else { 220.0 }
    }
}

/// An `ArUco` marker of side `side_mm` centred at the origin (x right, y up), cells from
/// [`super::ArucoDictionary::marker_cells`], a two-cell white quiet zone, on grey 128.
pub fn aruco_texture(cells: usize, bits: Vec<u8>, side_mm: f64) -> impl Fn(f64, f64) -> f64 {
    move |x, y| {
        let h = side_mm / 2.0;
        let quiet = side_mm / cells as f64;
        if x.abs() > h + 2.0 * quiet || y.abs() > h + 2.0 * quiet {
            return 128.0;
        }
        if x.abs() >= h || y.abs() >= h {
            return 230.0;
        }
        // Marker frame: y up, rows of the printed marker go down.
        let col = (((x + h) / side_mm) * cells as f64).floor() as usize;
        let row = (((h - y) / side_mm) * cells as f64).floor() as usize;
        if bits[row.min(cells - 1) * cells + col.min(cells - 1)] > 127 {
            230.0
        } else {
            25.0
        }
    }
}
