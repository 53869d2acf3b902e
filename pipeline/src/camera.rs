//! The RGB-D camera model: pinhole intrinsics plus Brown-Conrady / rational distortion, as the Azure
//! Kinect ROS driver publishes them (`rational_polynomial`, D = `[k1 k2 p1 p2 k3 k4 k5 k6]`).
//!
//! ```text
//!   camera (mm, x right, y down, z ahead) --project--> pixel (u right, v down)
//! ```

use serde::{Deserialize, Serialize};

/// How the distortion coefficients are to be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DistortionModel {
    /// OpenCV's rational model, `[k1 k2 p1 p2 k3 k4 k5 k6]` (`plumb_bob` is its special case k4 = k5 = k6 = 0).
    #[default]
    RationalPolynomial,
    /// `[k1 k2 p1 p2 k3]`, missing coefficients are zero.
    PlumbBob,
}

/// Intrinsics of the colour camera, the JSON of `marus plan --intrinsics CAMERA.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point u, pixels.
    pub cx: f64,
    /// Principal point v, pixels.
    pub cy: f64,
    /// Distortion model.
    #[serde(default)]
    pub distortion_model: DistortionModel,
    /// Distortion coefficients in OpenCV order; fewer than 8 are padded with zeros.
    #[serde(default)]
    pub distortion: Vec<f64>,
}
