//! `sensor_msgs/Image` and `sensor_msgs/CameraInfo` to marus images and intrinsics, checked: the
//! encoding must be one the Azure Kinect driver can publish, the layout (`step`, data length) must hold
//! the image it claims, and no size beyond [`MAX_IMAGE_SIDE_PX`] / [`MAX_IMAGE_BYTES`] is accepted.
//!
//! | stream | encodings | marus |
//! |---|---|---|
//! | colour | `bgra8` (the driver's), `bgr8`, `rgb8`, `rgba8` | RGB8 |
//! | depth | `16UC1`/`mono16` (mm), `32FC1` (m, the driver's `depth_unit:=32FC1`) | u16 mm, 0 = none |
//! | IR | `mono16`/`16UC1`, `mono8` (`rescale_ir_to_mono8`, scaled x257) | u16 |

use image::{ImageBuffer, Luma, RgbImage};
use marus_pipeline::{CameraIntrinsics, DistortionModel};

use super::msgs::sensor_msgs;
use crate::device::{DepthImage, IrImage};

/// Largest image side accepted, pixels (the Kinect's largest mode is 4096x3072).
pub const MAX_IMAGE_SIDE_PX: u32 = 16_384;
/// Largest image payload accepted, bytes.
pub const MAX_IMAGE_BYTES: usize = 256 << 20;

/// Why a ROS image or camera info cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImageDecodeError {
    /// The encoding is not one this stream accepts.
    #[error("{stream} image has encoding {encoding:?}, expected one of {expected}")]
    UnsupportedEncoding {
        /// Colour, depth or IR.
        stream: &'static str,
        /// What the message says.
        encoding: String,
        /// What is accepted.
        expected: &'static str,
    },
    /// Width, height, step and data length do not describe a valid image.
    #[error("{stream} image {width}x{height} step {step} with {data_len} bytes: {problem}")]
    BadLayout {
        /// Colour, depth or IR.
        stream: &'static str,
        /// Claimed width.
        width: u32,
        /// Claimed height.
        height: u32,
        /// Claimed row length, bytes.
        step: u32,
        /// Bytes present.
        data_len: usize,
        /// What is wrong.
        problem: &'static str,
    },
    /// The camera info cannot be turned into intrinsics.
    #[error("camera info: {0}")]
    BadCameraInfo(String),
}

/// Checks the layout and returns `(width, height, step)` as usize.
fn layout(
    stream: &'static str,
    image: &sensor_msgs::Image,
    bytes_per_pixel: usize,
) -> Result<(usize, usize, usize), ImageDecodeError> {
    let bad = |problem| ImageDecodeError::BadLayout {
        stream,
        width: image.width,
        height: image.height,
        step: image.step,
        data_len: image.data.len(),
        problem,
    };
    if image.width == 0 || image.height == 0 {
        return Err(bad("empty image"));
    }
    if image.width > MAX_IMAGE_SIDE_PX || image.height > MAX_IMAGE_SIDE_PX {
        return Err(bad("larger than 16384 px"));
    }
    let (width, height, step) = (image.width as usize, image.height as usize, image.step as usize);
    if step < width * bytes_per_pixel {
        return Err(bad("step shorter than a row of pixels"));
    }
    let needed = step.checked_mul(height).ok_or_else(|| bad("size overflows"))?;
    if needed > MAX_IMAGE_BYTES {
        return Err(bad("more than 256 MiB"));
    }
    if image.data.len() < needed {
        return Err(bad("data shorter than step x height"));
    }
    Ok((width, height, step))
}

/// A colour image as RGB8.
pub fn decode_rgb(image: &sensor_msgs::Image) -> Result<RgbImage, ImageDecodeError> {
    // (bytes per pixel, index of r, g, b)
    let (bpp, [r, g, b]) = match image.encoding.as_str() {
        "bgra8" => (4, [2, 1, 0]),
        "bgr8" => (3, [2, 1, 0]),
        "rgb8" => (3, [0, 1, 2]),
        "rgba8" => (4, [0, 1, 2]),
        other => {
            return Err(ImageDecodeError::UnsupportedEncoding {
                stream: "colour",
                encoding: other.to_string(),
                expected: "bgra8, bgr8, rgb8, rgba8",
            });
        }
    };
    let (width, height, step) = layout("colour", image, bpp)?;
    let mut out = Vec::with_capacity(width * height * 3);
    for row in image.data.chunks_exact(step).take(height) {
        for px in row[..width * bpp].chunks_exact(bpp) {
            out.extend_from_slice(&[px[r], px[g], px[b]]);
        }
    }
    Ok(RgbImage::from_raw(image.width, image.height, out).expect("width x height x 3 bytes were written"))
}

fn decode_u16(
    stream: &'static str,
    image: &sensor_msgs::Image,
) -> Result<ImageBuffer<Luma<u16>, Vec<u16>>, ImageDecodeError> {
    let (width, height, step) = layout(stream, image, 2)?;
    let big_endian = image.is_bigendian != 0;
    let mut out = Vec::with_capacity(width * height);
    for row in image.data.chunks_exact(step).take(height) {
        out.extend(row[..width * 2].chunks_exact(2).map(|b| {
            if big_endian {
                u16::from_be_bytes([b[0], b[1]])
            } else {
                u16::from_le_bytes([b[0], b[1]])
            }
        }));
    }
    Ok(ImageBuffer::from_raw(image.width, image.height, out).expect("width x height values were written"))
}

/// A depth image in millimetres (0 = no reading).
pub fn decode_depth_mm(image: &sensor_msgs::Image) -> Result<DepthImage, ImageDecodeError> {
    match image.encoding.as_str() {
        "16UC1" | "mono16" => decode_u16("depth", image),
        "32FC1" => {
            let (width, height, step) = layout("depth", image, 4)?;
            let big_endian = image.is_bigendian != 0;
            let mut out = Vec::with_capacity(width * height);
            for row in image.data.chunks_exact(step).take(height) {
                out.extend(row[..width * 4].chunks_exact(4).map(|b| {
                    let bytes = [b[0], b[1], b[2], b[3]];
                    let metres = if big_endian {
                        f32::from_be_bytes(bytes)
                    } else {
                        f32::from_le_bytes(bytes)
                    };
                    let mm = f64::from(metres) * 1000.0;
                    // NaN, non-positive and out-of-range depths are "no reading", as in 16UC1.
                    if (0.5..65_535.5).contains(&mm) {
                        mm.round() as u16
                    } else {
                        0
                    }
                }));
            }
            Ok(ImageBuffer::from_raw(image.width, image.height, out)
                .expect("width x height values were written"))
        }
        other => Err(ImageDecodeError::UnsupportedEncoding {
            stream: "depth",
            encoding: other.to_string(),
            expected: "16UC1, mono16, 32FC1",
        }),
    }
}

/// An infrared image, 16-bit.
pub fn decode_ir(image: &sensor_msgs::Image) -> Result<IrImage, ImageDecodeError> {
    match image.encoding.as_str() {
        "mono16" | "16UC1" => decode_u16("IR", image),
        "mono8" | "8UC1" => {
            let (width, height, step) = layout("IR", image, 1)?;
            let mut out = Vec::with_capacity(width * height);
            for row in image.data.chunks_exact(step).take(height) {
                out.extend(row[..width].iter().map(|&v| u16::from(v) * 257));
            }
            Ok(ImageBuffer::from_raw(image.width, image.height, out)
                .expect("width x height values were written"))
        }
        other => Err(ImageDecodeError::UnsupportedEncoding {
            stream: "IR",
            encoding: other.to_string(),
            expected: "mono16, 16UC1, mono8",
        }),
    }
}

/// Camera info to intrinsics: `K = [fx 0 cx; 0 fy cy; 0 0 1]`, `D` in OpenCV order for
/// `rational_polynomial` (8 values, the Kinect's) or `plumb_bob` (5).
pub fn intrinsics_from_camera_info(
    info: &sensor_msgs::CameraInfo,
) -> Result<CameraIntrinsics, ImageDecodeError> {
    let (model, count) = match info.distortion_model.as_str() {
        "rational_polynomial" => (DistortionModel::RationalPolynomial, 8),
        "plumb_bob" => (DistortionModel::PlumbBob, 5),
        other => {
            return Err(ImageDecodeError::BadCameraInfo(format!(
                "distortion model {other:?} is not supported (rational_polynomial, plumb_bob)"
            )));
        }
    };
    if info.D.len() < count {
        return Err(ImageDecodeError::BadCameraInfo(format!(
            "{} needs {count} distortion coefficients, D has {}",
            info.distortion_model,
            info.D.len()
        )));
    }
    let k = &info.K;
    if [k[1], k[3], k[6], k[7], k[8] - 1.0]
        .iter()
        .any(|v| v.abs() > 1e-9)
    {
        return Err(ImageDecodeError::BadCameraInfo(format!(
            "K is not [fx 0 cx; 0 fy cy; 0 0 1]: {k:?}"
        )));
    }
    let intrinsics = CameraIntrinsics {
        width: info.width,
        height: info.height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        distortion_model: model,
        distortion: info.D[..count].to_vec(),
    };
    intrinsics
        .validate()
        .map_err(|e| ImageDecodeError::BadCameraInfo(e.to_string()))?;
    Ok(intrinsics)
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;

    fn image(width: u32, height: u32, encoding: &str, step: u32, data: Vec<u8>) -> sensor_msgs::Image {
        sensor_msgs::Image {
            width,
            height,
            encoding: encoding.to_string(),
            step,
            data,
            ..Default::default()
        }
    }

    #[test]
    fn bgra_with_row_padding_becomes_rgb() {
        // 2x2, step 12 (4 bytes of padding per row).
        let data = vec![
            1, 2, 3, 255, 4, 5, 6, 255, 0, 0, 0, 0, //
            7, 8, 9, 255, 10, 11, 12, 255, 0, 0, 0, 0,
        ];
        let rgb = decode_rgb(&image(2, 2, "bgra8", 12, data)).expect("valid");
        assert_eq!(rgb.as_raw(), &vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
    }

    #[test]
    fn depth_in_metres_and_big_endian_ir_decode_exactly() {
        let metres: Vec<u8> = [0.5f32, f32::NAN, 0.0, 1.2345]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let depth = decode_depth_mm(&image(4, 1, "32FC1", 16, metres)).expect("valid");
        assert_eq!(depth.as_raw(), &vec![500, 0, 0, 1235]);
        let mut ir = image(2, 1, "mono16", 4, vec![0x12, 0x34, 0xff, 0x00]);
        ir.is_bigendian = 1;
        assert_eq!(decode_ir(&ir).expect("valid").as_raw(), &vec![0x1234, 0xff00]);
        let ir8 = decode_ir(&image(2, 1, "mono8", 2, vec![1, 255])).expect("valid");
        assert_eq!(ir8.as_raw(), &vec![257, 65535]);
    }

    #[test]
    fn lying_layouts_and_encodings_are_rejected() {
        assert!(matches!(
            decode_rgb(&image(4, 4, "bgra8", 16, vec![0; 60])),
            Err(ImageDecodeError::BadLayout {
                problem: "data shorter than step x height",
                ..
            })
        ));
        assert!(matches!(
            decode_rgb(&image(4, 4, "bgra8", 8, vec![0; 64])),
            Err(ImageDecodeError::BadLayout { .. })
        ));
        assert!(matches!(
            decode_depth_mm(&image(20_000, 1, "16UC1", 40_000, vec![])),
            Err(ImageDecodeError::BadLayout { .. })
        ));
        assert!(matches!(
            decode_depth_mm(&image(1, 1, "8UC3", 3, vec![0; 3])),
            Err(ImageDecodeError::UnsupportedEncoding { .. })
        ));
    }

    #[test]
    fn kinect_camera_info_becomes_intrinsics_in_opencv_order() {
        let d = vec![0.46, -2.6, 0.0007, -0.0003, 1.5, 0.34, -2.43, 1.43];
        let info = sensor_msgs::CameraInfo {
            width: 1280,
            height: 720,
            distortion_model: "rational_polynomial".to_string(),
            D: d.clone(),
            K: [607.0, 0.0, 638.3, 0.0, 606.6, 367.4, 0.0, 0.0, 1.0],
            ..Default::default()
        };
        let k = intrinsics_from_camera_info(&info).expect("valid");
        assert_eq!(
            (k.width, k.height, k.fx, k.fy, k.cx, k.cy),
            (1280, 720, 607.0, 606.6, 638.3, 367.4)
        );
        assert_eq!(k.distortion, d);
        assert_eq!(k.distortion_model, DistortionModel::RationalPolynomial);
        let fisheye = sensor_msgs::CameraInfo {
            distortion_model: "equidistant".to_string(),
            ..info
        };
        assert!(matches!(
            intrinsics_from_camera_info(&fisheye),
            Err(ImageDecodeError::BadCameraInfo(_))
        ));
    }
}
