//! Loading and checking the three camera images of one frame: colour (RGB8), depth (16-bit mm,
//! registered to colour, 0 = no reading) and infrared (8- or 16-bit, registered to colour).
//!
//! Every failure names the file and what is wrong with it (an 8-bit depth PNG, a size that does not
//! match the intrinsics); a PNG header is never trusted for an allocation beyond [`MAX_IMAGE_BYTES`].

use std::path::{Path, PathBuf};

pub use image;
use image::{DynamicImage, ImageBuffer, ImageReader, Limits, Luma, RgbImage};

/// Depth image: z along the optical axis in millimetres, registered to colour; 0 = no reading.
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;
/// Infrared image registered to colour (8-bit files are scaled by 257 to the 16-bit range).
pub type IrImage = ImageBuffer<Luma<u16>, Vec<u16>>;

/// Largest decoded image accepted, bytes (a 4K RGBA16 frame is 66 MB).
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;
/// Largest image side accepted, pixels.
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// Why an image of a frame is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ImageLoadError {
    /// The file is missing, unreadable or not a decodable image.
    #[error("cannot read {role} image {path}: {source}")]
    Decode {
        /// Which image of the frame (colour, depth, infrared).
        role: &'static str,
        /// The file.
        path: PathBuf,
        /// What the decoder said.
        source: image::ImageError,
    },
    /// The file decodes but holds the wrong kind of pixels.
    #[error("{role} image {path} has {found} pixels, expected {expected}")]
    WrongFormat {
        /// Which image.
        role: &'static str,
        /// The file.
        path: PathBuf,
        /// What was expected.
        expected: &'static str,
        /// What the file holds.
        found: String,
    },
    /// The image size does not match the camera (or the other images of the frame).
    #[error("{role} image {path} is {found_width}x{found_height}, expected {width}x{height} (the {against})")]
    SizeMismatch {
        /// Which image.
        role: &'static str,
        /// The file.
        path: PathBuf,
        /// Expected width.
        width: u32,
        /// Expected height.
        height: u32,
        /// Found width.
        found_width: u32,
        /// Found height.
        found_height: u32,
        /// What the size is compared against.
        against: &'static str,
    },
    /// The file could not be written.
    #[error("cannot write {role} image {path}: {source}")]
    Encode {
        /// Which image.
        role: &'static str,
        /// The file.
        path: PathBuf,
        /// What the encoder said.
        source: image::ImageError,
    },
}

fn decode(path: &Path, role: &'static str) -> Result<DynamicImage, ImageLoadError> {
    let decode_error = |source| ImageLoadError::Decode {
        role,
        path: path.to_path_buf(),
        source,
    };
    let mut reader = ImageReader::open(path)
        .map_err(|e| decode_error(image::ImageError::IoError(e)))?
        .with_guessed_format()
        .map_err(|e| decode_error(image::ImageError::IoError(e)))?;
    let mut limits = Limits::default();
    limits.max_alloc = Some(MAX_IMAGE_BYTES);
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    reader.limits(limits);
    reader.decode().map_err(decode_error)
}

fn describe(image: &DynamicImage) -> String {
    format!("{:?}", image.color())
}

/// Loads an 8-bit colour PNG (RGB, or RGBA with the alpha dropped).
pub fn load_rgb(path: &Path) -> Result<RgbImage, ImageLoadError> {
    match decode(path, "colour")? {
        DynamicImage::ImageRgb8(image) => Ok(image),
        rgba @ DynamicImage::ImageRgba8(_) => Ok(rgba.to_rgb8()),
        other => Err(ImageLoadError::WrongFormat {
            role: "colour",
            path: path.to_path_buf(),
            expected: "8-bit RGB",
            found: describe(&other),
        }),
    }
}

/// Loads a 16-bit single-channel depth PNG (millimetres); anything else (an 8-bit PNG most of all,
/// which would silently mean depths of at most 255 mm) is an error.
pub fn load_depth(path: &Path) -> Result<DepthImage, ImageLoadError> {
    match decode(path, "depth")? {
        DynamicImage::ImageLuma16(image) => Ok(image),
        other => Err(ImageLoadError::WrongFormat {
            role: "depth",
            path: path.to_path_buf(),
            expected: "16-bit single-channel (grey) millimetre",
            found: describe(&other),
        }),
    }
}

/// Loads an infrared PNG, 16-bit or 8-bit single channel (8-bit values are scaled by 257).
pub fn load_ir(path: &Path) -> Result<IrImage, ImageLoadError> {
    match decode(path, "infrared")? {
        DynamicImage::ImageLuma16(image) => Ok(image),
        DynamicImage::ImageLuma8(image) => {
            let (width, height) = image.dimensions();
            let pixels = image.into_raw().into_iter().map(|v| u16::from(v) * 257).collect();
            Ok(IrImage::from_raw(width, height, pixels).expect("same pixel count as the 8-bit image"))
        }
        other => Err(ImageLoadError::WrongFormat {
            role: "infrared",
            path: path.to_path_buf(),
            expected: "8- or 16-bit single-channel (grey)",
            found: describe(&other),
        }),
    }
}

/// Checks that an image of `role` at `path` is `width x height`.
pub fn check_size(
    role: &'static str,
    path: &Path,
    found: (u32, u32),
    expected: (u32, u32),
    against: &'static str,
) -> Result<(), ImageLoadError> {
    if found == expected {
        return Ok(());
    }
    Err(ImageLoadError::SizeMismatch {
        role,
        path: path.to_path_buf(),
        width: expected.0,
        height: expected.1,
        found_width: found.0,
        found_height: found.1,
        against,
    })
}

/// The three images of one camera frame, all registered to colour and of the same size.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    /// Colour.
    pub rgb: RgbImage,
    /// Depth, mm.
    pub depth: DepthImage,
    /// Infrared.
    pub ir: IrImage,
}

impl RgbdFrame {
    /// Loads the three PNGs of a frame and checks that each has the camera's size.
    pub fn load(
        rgb_path: &Path,
        depth_path: &Path,
        ir_path: &Path,
        camera_size: (u32, u32),
    ) -> Result<Self, ImageLoadError> {
        let rgb = load_rgb(rgb_path)?;
        check_size(
            "colour",
            rgb_path,
            rgb.dimensions(),
            camera_size,
            "camera intrinsics",
        )?;
        let depth = load_depth(depth_path)?;
        check_size(
            "depth",
            depth_path,
            depth.dimensions(),
            camera_size,
            "camera intrinsics",
        )?;
        let ir = load_ir(ir_path)?;
        check_size(
            "infrared",
            ir_path,
            ir.dimensions(),
            camera_size,
            "camera intrinsics",
        )?;
        Ok(Self { rgb, depth, ir })
    }

    /// Writes the three images as PNGs (RGB8, 16-bit depth, 16-bit IR).
    pub fn save(&self, rgb_path: &Path, depth_path: &Path, ir_path: &Path) -> Result<(), ImageLoadError> {
        fn encode<'p>(
            role: &'static str,
            path: &'p Path,
        ) -> impl FnOnce(image::ImageError) -> ImageLoadError + 'p {
            move |source| ImageLoadError::Encode {
                role,
                path: path.to_path_buf(),
                source,
            }
        }
        self.rgb.save(rgb_path).map_err(encode("colour", rgb_path))?;
        self.depth.save(depth_path).map_err(encode("depth", depth_path))?;
        self.ir.save(ir_path).map_err(encode("infrared", ir_path))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::GrayImage;

    #[test]
    fn eight_bit_depth_is_refused_with_the_file_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("depth8.png");
        GrayImage::from_pixel(8, 4, Luma([200]))
            .save(&path)
            .expect("write");
        let message = load_depth(&path).expect_err("8-bit").to_string();
        assert!(
            message.contains("depth8.png") && message.contains("16-bit"),
            "{message}"
        );
    }

    #[test]
    fn frame_round_trips_and_size_mismatch_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let frame = RgbdFrame {
            rgb: RgbImage::from_pixel(6, 4, image::Rgb([10, 20, 30])),
            depth: DepthImage::from_pixel(6, 4, Luma([812])),
            ir: IrImage::from_pixel(6, 4, Luma([40_000])),
        };
        let (c, d, i) = (
            dir.path().join("c.png"),
            dir.path().join("d.png"),
            dir.path().join("i.png"),
        );
        frame.save(&c, &d, &i).expect("write");
        let back = RgbdFrame::load(&c, &d, &i, (6, 4)).expect("read");
        assert_eq!(back.depth.get_pixel(3, 2).0[0], 812);
        assert_eq!(back.ir.get_pixel(0, 0).0[0], 40_000);
        assert_eq!(back.rgb.get_pixel(5, 3).0, [10, 20, 30]);
        let message = RgbdFrame::load(&c, &d, &i, (7, 4)).expect_err("size").to_string();
        assert!(message.contains("c.png") && message.contains("6x4"), "{message}");
        let missing = RgbdFrame::load(&dir.path().join("none.png"), &d, &i, (6, 4)).expect_err("missing");
        assert!(missing.to_string().contains("none.png"));
    }

    #[test]
    fn eight_bit_ir_is_scaled_to_sixteen() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("ir8.png");
        GrayImage::from_pixel(3, 3, Luma([255]))
            .save(&path)
            .expect("write");
        assert_eq!(load_ir(&path).expect("read").get_pixel(1, 1).0[0], u16::MAX);
    }
}
