//! Chessboard-corner and `ArUco` detection and pose from images, through `OpenCV` (the `opencv` cargo
//! feature; Debian's libopencv-dev 4.6, whose `ArUco` API is the contrib module's
//! `cv::aruco::detectMarkers`).
//!
//! ```text
//!   board frame: inner corner (c, r) at (c * square, r * square, 0) mm, index r * columns + c
//!   aruco frame: centre of the marker, x right, y up, z out of the marker (OpenCV's convention)
//!   camera_from_board / camera_from_aruco: from solvePnP with the camera's distortion
//! ```
//!
//! `findChessboardCorners` returns the grid in one of two orders (a 180 degree turn of the board
//! is ambiguous); [`detect_chessboard`] fixes it so corner 0 is the grid corner nearer the image's
//! top-left (smaller `u + v`), so an operator can tell from the image which corner is which.

use image::GrayImage;
use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, TermCriteria_Type, Vector, no_array};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};

use crate::camera::{CameraIntrinsics, DistortionModel};

/// Detection failures.
#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    /// `OpenCV` reported an error.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// No chessboard of the given size was found.
    #[error("no chessboard with {columns} x {rows} inner corners found in the image")]
    NoChessboard {
        /// Inner corners per row.
        columns: u32,
        /// Inner corners per column.
        rows: u32,
    },
    /// A bad pattern or marker description.
    #[error("invalid {what}: {reason}")]
    Invalid {
        /// What was invalid.
        what: &'static str,
        /// Why.
        reason: String,
    },
    /// An image file could not be read.
    #[error("cannot read the image {path}: {message}")]
    Image {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        message: String,
    },
    /// solvePnP did not converge.
    #[error("the pose could not be estimated from {points} points")]
    PoseFailed {
        /// Points given.
        points: usize,
    },
}

/// A chessboard: inner-corner counts and the square size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChessboardPattern {
    /// Inner corners along a row (`OpenCV` `patternSize.width`).
    pub columns: u32,
    /// Inner corners along a column (`patternSize.height`).
    pub rows: u32,
    /// Side of one square, mm.
    pub square_mm: f64,
}

impl ChessboardPattern {
    /// The inner corners in the board frame, index `r * columns + c`.
    pub fn corners_board_mm(&self) -> Vec<Point3<f64>> {
        (0..self.rows)
            .flat_map(|r| {
                (0..self.columns).map(move |c| {
                    Point3::new(f64::from(c) * self.square_mm, f64::from(r) * self.square_mm, 0.0)
                })
            })
            .collect()
    }

    fn validate(&self) -> Result<(), DetectError> {
        if self.columns < 2 || self.rows < 2 || self.columns > 100 || self.rows > 100 {
            return Err(DetectError::Invalid {
                what: "chessboard pattern",
                reason: format!("{} x {} inner corners (2..=100 each)", self.columns, self.rows),
            });
        }
        if !(self.square_mm.is_finite() && self.square_mm > 0.0) {
            return Err(DetectError::Invalid {
                what: "square size",
                reason: format!("{} mm", self.square_mm),
            });
        }
        Ok(())
    }
}

/// Reads an image file (PNG, 8 or 16 bit, grey or colour) as 8-bit grey.
pub fn load_gray(path: &std::path::Path) -> Result<GrayImage, DetectError> {
    let image = image::open(path).map_err(|e| DetectError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    Ok(image.to_luma8())
}

fn to_mat(image: &GrayImage) -> Result<Mat, DetectError> {
    let (w, h) = image.dimensions();
    let view = Mat::new_rows_cols_with_data(h as i32, w as i32, image.as_raw())?;
    Ok(view.try_clone()?)
}

/// The inner corners of `pattern` in `image`, sub-pixel refined, in the board's index order (see
/// the module documentation for the orientation rule), pixels.
pub fn detect_chessboard(
    image: &GrayImage,
    pattern: &ChessboardPattern,
) -> Result<Vec<Point2<f64>>, DetectError> {
    pattern.validate()?;
    let mat = to_mat(image)?;
    let size = Size::new(pattern.columns as i32, pattern.rows as i32);
    let mut corners: Vector<Point2f> = Vector::new();
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
    let found = calib3d::find_chessboard_corners(&mat, size, &mut corners, flags)?;
    if !found || corners.len() != (pattern.columns * pattern.rows) as usize {
        return Err(DetectError::NoChessboard {
            columns: pattern.columns,
            rows: pattern.rows,
        });
    }
    // The refinement window must stay inside one square: a quarter of the smallest corner spacing.
    let points: Vec<Point2f> = corners.to_vec();
    let spacing = points
        .windows(2)
        .map(|w| ((w[1].x - w[0].x).powi(2) + (w[1].y - w[0].y).powi(2)).sqrt())
        .fold(f32::MAX, f32::min);
    let half_window = ((spacing / 4.0).floor() as i32).clamp(2, 11);
    let criteria = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 + TermCriteria_Type::EPS as i32,
        50,
        0.001,
    )?;
    imgproc::corner_sub_pix(
        &mat,
        &mut corners,
        Size::new(half_window, half_window),
        Size::new(-1, -1),
        criteria,
    )?;
    let mut out: Vec<Point2<f64>> = corners
        .iter()
        .map(|p| Point2::new(f64::from(p.x), f64::from(p.y)))
        .collect();
    let (first, last) = (out[0], out[out.len() - 1]);
    if last.x + last.y < first.x + first.y {
        out.reverse();
    }
    Ok(out)
}

fn camera_matrices(intrinsics: &CameraIntrinsics) -> Result<(Mat, Mat), DetectError> {
    let k = [
        intrinsics.fx,
        0.0,
        intrinsics.cx,
        0.0,
        intrinsics.fy,
        intrinsics.cy,
        0.0,
        0.0,
        1.0,
    ];
    let camera = Mat::new_rows_cols_with_data(3, 3, &k)?.try_clone()?;
    let count = match intrinsics.distortion_model {
        DistortionModel::RationalPolynomial => 8,
        DistortionModel::PlumbBob => 5,
    };
    let mut d: Vec<f64> = intrinsics.distortion.iter().copied().take(count).collect();
    d.resize(count, 0.0);
    let distortion = Mat::new_rows_cols_with_data(1, count as i32, &d)?.try_clone()?;
    Ok((camera, distortion))
}

/// `camera_from_object` from 3D-2D correspondences by `solvePnP` (`method`: a
/// `calib3d::SOLVEPNP_*` constant), with the camera's distortion.
pub fn solve_pose(
    object_mm: &[Point3<f64>],
    image_px: &[Point2<f64>],
    intrinsics: &CameraIntrinsics,
    method: i32,
) -> Result<Isometry3<f64>, DetectError> {
    if object_mm.len() != image_px.len() || object_mm.len() < 4 {
        return Err(DetectError::Invalid {
            what: "pose correspondences",
            reason: format!(
                "{} object points for {} image points (4 or more pairs needed)",
                object_mm.len(),
                image_px.len()
            ),
        });
    }
    let object: Vector<Point3f> = object_mm
        .iter()
        .map(|p| Point3f::new(p.x as f32, p.y as f32, p.z as f32))
        .collect();
    let image: Vector<Point2f> = image_px
        .iter()
        .map(|p| Point2f::new(p.x as f32, p.y as f32))
        .collect();
    let (camera, distortion) = camera_matrices(intrinsics)?;
    let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
    let ok = calib3d::solve_pnp(
        &object,
        &image,
        &camera,
        &distortion,
        &mut rvec,
        &mut tvec,
        false,
        method,
    )?;
    if !ok {
        return Err(DetectError::PoseFailed {
            points: object_mm.len(),
        });
    }
    let mut rmat = Mat::default();
    calib3d::rodrigues(&rvec, &mut rmat, &mut no_array())?;
    let r = Matrix3::from_fn(|i, j| rmat.at_2d::<f64>(i as i32, j as i32).copied().unwrap_or(f64::NAN));
    let t = Vector3::from_fn(|i, _| tvec.at::<f64>(i as i32).copied().unwrap_or(f64::NAN));
    if !(r.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite())) {
        return Err(DetectError::PoseFailed {
            points: object_mm.len(),
        });
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

/// `camera_from_board` from detected corners (all of them, in board index order).
pub fn chessboard_pose(
    corners_px: &[Point2<f64>],
    pattern: &ChessboardPattern,
    intrinsics: &CameraIntrinsics,
) -> Result<Isometry3<f64>, DetectError> {
    solve_pose(
        &pattern.corners_board_mm(),
        corners_px,
        intrinsics,
        calib3d::SOLVEPNP_ITERATIVE,
    )
}

/// The predefined `ArUco` dictionaries we accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArucoDictionary {
    /// `DICT_4X4_50`.
    Dict4x4_50,
    /// `DICT_5X5_100`.
    Dict5x5_100,
    /// `DICT_6X6_250`.
    Dict6x6_250,
    /// `DICT_ARUCO_ORIGINAL` (the `aruco_ros` default).
    Original,
}

impl ArucoDictionary {
    /// Parses `4x4_50`, `5x5_100`, `6x6_250`, `original`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "4x4_50" => Some(Self::Dict4x4_50),
            "5x5_100" => Some(Self::Dict5x5_100),
            "6x6_250" => Some(Self::Dict6x6_250),
            "original" => Some(Self::Original),
            _ => None,
        }
    }

    fn load(self) -> Result<opencv::core::Ptr<aruco::Dictionary>, DetectError> {
        let name = match self {
            Self::Dict4x4_50 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_4X4_50,
            Self::Dict5x5_100 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_5X5_100,
            Self::Dict6x6_250 => aruco::PREDEFINED_DICTIONARY_NAME::DICT_6X6_250,
            Self::Original => aruco::PREDEFINED_DICTIONARY_NAME::DICT_ARUCO_ORIGINAL,
        };
        Ok(aruco::get_predefined_dictionary(name)?)
    }

    /// The marker's cells (border included) as 0 = black / 255 = white, row-major, `cells` x `cells`
    /// with `cells` = marker bits + 2. For rendering test images.
    pub fn marker_cells(self, id: i32) -> Result<(usize, Vec<u8>), DetectError> {
        let dictionary = self.load()?;
        let cells = dictionary.marker_size() + 2;
        let mut image = Mat::default();
        aruco::draw_marker(&dictionary, id, cells, &mut image, 1)?;
        let data = image.data_bytes()?.to_vec();
        Ok((cells as usize, data))
    }
}

/// One detected `ArUco` marker: its id and corners (top-left, top-right, bottom-right, bottom-left
/// of the marker as printed), pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct ArucoDetection {
    /// Marker id in its dictionary.
    pub id: i32,
    /// The four corners, sub-pixel refined.
    pub corners_px: [Point2<f64>; 4],
}

/// All markers of `dictionary` in `image`.
pub fn detect_aruco(
    image: &GrayImage,
    dictionary: ArucoDictionary,
) -> Result<Vec<ArucoDetection>, DetectError> {
    let mat = to_mat(image)?;
    let dict = dictionary.load()?;
    let mut parameters = aruco::DetectorParameters::create()?;
    parameters.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
    let mut corners: Vector<Vector<Point2f>> = Vector::new();
    let mut ids: Vector<i32> = Vector::new();
    let mut rejected: Vector<Vector<Point2f>> = Vector::new();
    aruco::detect_markers(&mat, &dict, &mut corners, &mut ids, &parameters, &mut rejected)?;
    let mut out = Vec::with_capacity(ids.len());
    for (id, quad) in ids.iter().zip(corners.iter()) {
        let q: Vec<Point2<f64>> = quad
            .iter()
            .map(|p| Point2::new(f64::from(p.x), f64::from(p.y)))
            .collect();
        if let [a, b, c, d] = q[..] {
            out.push(ArucoDetection {
                id,
                corners_px: [a, b, c, d],
            });
        }
    }
    Ok(out)
}

/// `camera_from_aruco` of a detected marker of side `side_mm` (`SOLVEPNP_IPPE_SQUARE`, the corner
/// order of `estimatePoseSingleMarkers`).
pub fn aruco_pose(
    detection: &ArucoDetection,
    side_mm: f64,
    intrinsics: &CameraIntrinsics,
) -> Result<Isometry3<f64>, DetectError> {
    if !(side_mm.is_finite() && side_mm > 0.0) {
        return Err(DetectError::Invalid {
            what: "marker side",
            reason: format!("{side_mm} mm"),
        });
    }
    let h = side_mm / 2.0;
    let object = [
        Point3::new(-h, h, 0.0),
        Point3::new(h, h, 0.0),
        Point3::new(h, -h, 0.0),
        Point3::new(-h, -h, 0.0),
    ];
    solve_pose(
        &object,
        &detection.corners_px,
        intrinsics,
        calib3d::SOLVEPNP_IPPE_SQUARE,
    )
}

pub mod synthetic;

#[cfg(test)]
mod tests;
