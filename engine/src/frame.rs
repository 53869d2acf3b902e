//! A tracked ultrasound frame: the image, where it was in space, when, and which sweep segment it belongs to.

use nalgebra::Matrix4;

use crate::image::GrayImage;

/// The part of a sweep a frame belongs to. The sweep controller starts a new segment after every
/// re-registration; the engine applies one rigid correction per segment.
pub type SegmentId = u32;

/// One B-mode frame with its pose.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedFrame {
    /// The B-mode image, already in PLUS's MF orientation (x = lateral, y = depth increasing downwards).
    pub image: GrayImage,
    /// Maps pixel coordinates `(column, row, 0, 1)` to millimetres in the reference space. Affine: it
    /// carries the mm-per-pixel scale, like PLUS's `ImageToReference`.
    pub reference_from_image: Matrix4<f64>,
    /// Acquisition time, seconds (the device clock, not the wall clock).
    pub timestamp_s: f64,
    /// False when the tracker or the image was invalid for this frame; invalid frames are kept in
    /// recordings but never compounded.
    pub valid: bool,
    /// The sweep segment (0 for a sweep without re-registration).
    pub segment: SegmentId,
}

impl TrackedFrame {
    /// A valid frame in segment 0.
    pub fn new(image: GrayImage, reference_from_image: Matrix4<f64>, timestamp_s: f64) -> Self {
        Self {
            image,
            reference_from_image,
            timestamp_s,
            valid: true,
            segment: 0,
        }
    }

    /// The same pose, time and bookkeeping with another image of the same size (for example the frame's
    /// segmentation mask, compounded like the frame), without copying this frame's pixels.
    #[must_use]
    pub fn with_image(&self, image: GrayImage) -> Self {
        Self {
            image,
            reference_from_image: self.reference_from_image,
            timestamp_s: self.timestamp_s,
            valid: self.valid,
            segment: self.segment,
        }
    }

    /// Whether the pose is usable: finite, affine (last row 0 0 0 1) and invertible.
    pub fn pose_is_usable(&self) -> bool {
        pose_is_usable(&self.reference_from_image)
    }
}

/// Whether an affine 4x4 pose is finite, has the last row `0 0 0 1` and an invertible linear part.
pub fn pose_is_usable(m: &Matrix4<f64>) -> bool {
    if m.iter().any(|v| !v.is_finite()) {
        return false;
    }
    let last_row_ok = m[(3, 0)].abs() < 1e-9
        && m[(3, 1)].abs() < 1e-9
        && m[(3, 2)].abs() < 1e-9
        && (m[(3, 3)] - 1.0).abs() < 1e-9;
    let det = m.fixed_view::<3, 3>(0, 0).determinant();
    last_row_ok && det.abs() > 1e-12
}
