//! `marus calibrate`: hand-eye calibration (`base_from_camera`) from paired points.
//!
//! - `--pairs PAIRS.json`: `{"camera_mm": [[x,y,z],...], "base_mm": [[x,y,z],...]}`, the same points in the
//!   camera and the robot base frame (at least 4, not collinear).
//! - With the `opencv` feature, `--chessboard IMG...` instead: each image shows a chessboard; its inner
//!   corners' camera-frame positions come from the board pose (solvePnP with `--intrinsics CAMERA.json`) and
//!   their base-frame positions from `--board-base BOARD.json`, the corners touched with the robot's
//!   pointer tool:
//!   `{"columns": 9, "rows": 6, "square_mm": 25.0, "views": [{"corners": [0, 8, 45], "base_mm": [[x,y,z],
//!   ...]}, ...]}`, one view per image in the same order; corner index `r * columns + c`, corner 0 being the
//!   grid corner nearer the image's top-left. `--aruco IMG --aruco-side-mm S` also writes `base_from_aruco`
//!   (the `ArUco` route: fixed once, then `base_from_camera = base_from_aruco * aruco_from_camera`).
//!
//! `CALIB.json`: `base_from_camera` (row-major 4x4), `residuals_mm` (every pair), `excluded` (outliers),
//! `rms_mm`, `noise_sd_mm`, `threshold_mm`, `pair_count` (and `base_from_aruco` when asked).

use std::path::PathBuf;

use anyhow::{Context, bail};
use marus::inputs::{PointPairs, parse_pairs_json, robust_params};
use marus_pipeline::calibration::{CalibrationFile, calibrate_hand_eye, row_major};

/// `marus calibrate --pairs PAIRS.json --output CALIB.json`
#[derive(clap::Args, Debug)]
pub struct CalibrateArgs {
    /// `{"camera_mm": [...], "base_mm": [...]}`
    #[arg(long)]
    pub pairs: Option<PathBuf>,
    /// Output JSON: `base_from_camera` (row-major 4x4) and per-point residuals.
    #[arg(long)]
    pub output: PathBuf,
    /// Smallest outlier threshold, mm (pairs within it are never rejected).
    #[arg(long, default_value_t = 1.0)]
    pub outlier_floor_mm: f64,
    /// Chessboard images (`opencv` feature); needs `--intrinsics` and `--board-base`.
    #[cfg(feature = "opencv")]
    #[arg(long, num_args = 1.., conflicts_with = "pairs")]
    pub chessboard: Vec<PathBuf>,
    /// Camera intrinsics JSON (`CAMERA.json` of `marus plan`), for `--chessboard` / `--aruco`.
    #[cfg(feature = "opencv")]
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// The board and the base-frame positions of the touched corners, per image.
    #[cfg(feature = "opencv")]
    #[arg(long)]
    pub board_base: Option<PathBuf>,
    /// An image of the `ArUco` marker fixed to the base: also write `base_from_aruco`.
    #[cfg(feature = "opencv")]
    #[arg(long, requires = "aruco_side_mm")]
    pub aruco: Option<PathBuf>,
    /// Side of the `ArUco` marker, mm.
    #[cfg(feature = "opencv")]
    #[arg(long)]
    pub aruco_side_mm: Option<f64>,
    /// `ArUco` dictionary: `4x4_50`, `5x5_100`, `6x6_250` or `original`.
    #[cfg(feature = "opencv")]
    #[arg(long, default_value = "4x4_50")]
    pub aruco_dictionary: String,
    /// Marker id to use when the image shows several.
    #[cfg(feature = "opencv")]
    #[arg(long)]
    pub aruco_id: Option<i32>,
}

/// The output file: the calibration plus, with `--aruco`, `base_from_aruco`.
#[derive(serde::Serialize)]
struct Output {
    #[serde(flatten)]
    calibration: CalibrationFile,
    #[serde(skip_serializing_if = "Option::is_none")]
    base_from_aruco: Option<[f64; 16]>,
}

fn read_pairs(path: &std::path::Path) -> anyhow::Result<PointPairs> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the pairs file {}", path.display()))?;
    Ok(parse_pairs_json(&text, &path.display().to_string())?)
}

pub fn run(args: &CalibrateArgs) -> anyhow::Result<()> {
    let params = robust_params(args.outlier_floor_mm)?;
    #[cfg(feature = "opencv")]
    let (camera, base, source, base_from_aruco) = if args.chessboard.is_empty() {
        let Some(path) = &args.pairs else {
            bail!("give --pairs PAIRS.json or --chessboard IMAGES...")
        };
        let (camera, base) = read_pairs(path)?;
        (
            camera,
            base,
            path.display().to_string(),
            aruco_route::base_from_aruco_if_asked(args, None)?,
        )
    } else {
        let ((camera, base), intrinsics) = chessboard::pairs(args)?;
        let aruco = aruco_route::base_from_aruco_if_asked(args, Some(&intrinsics))?;
        (camera, base, "the chessboard images".to_owned(), aruco)
    };
    #[cfg(not(feature = "opencv"))]
    let (camera, base, source, base_from_aruco) = {
        let Some(path) = &args.pairs else {
            bail!("give --pairs PAIRS.json (chessboard images need the `opencv` feature)")
        };
        let (camera, base) = read_pairs(path)?;
        (
            camera,
            base,
            path.display().to_string(),
            None::<nalgebra::Isometry3<f64>>,
        )
    };

    let calibration = calibrate_hand_eye(&camera, &base, &params).with_context(|| source.clone())?;
    let output = Output {
        calibration: CalibrationFile::from_calibration(&calibration),
        base_from_aruco: base_from_aruco
            .map(|camera_from_aruco| row_major(&(calibration.base_from_camera * camera_from_aruco))),
    };
    let json = serde_json::to_string_pretty(&output).context("serialising the calibration")?;
    std::fs::write(&args.output, json + "\n")
        .with_context(|| format!("cannot write the calibration {}", args.output.display()))?;
    println!(
        "base_from_camera from {} pairs: RMS residual {:.2} mm, {} outlier(s) excluded {:?}",
        camera.len(),
        calibration.rms_mm,
        calibration.excluded.len(),
        calibration.excluded
    );
    Ok(())
}

#[cfg(feature = "opencv")]
mod chessboard {
    //! `--chessboard`: paired points from chessboard images and the touched corners.
    use super::CalibrateArgs;
    use anyhow::{Context, bail};
    use marus::inputs::{BoardBase, PointPairs};
    use marus_pipeline::CameraIntrinsics;
    use marus_pipeline::calibration::detect::{
        ChessboardPattern, chessboard_pose, detect_chessboard, load_gray,
    };
    use nalgebra::Point3;

    /// Camera-frame and base-frame positions of every touched corner, and the intrinsics.
    pub fn pairs(args: &CalibrateArgs) -> anyhow::Result<(PointPairs, CameraIntrinsics)> {
        let Some(intrinsics_path) = &args.intrinsics else {
            bail!("--chessboard needs --intrinsics CAMERA.json")
        };
        let Some(board_path) = &args.board_base else {
            bail!("--chessboard needs --board-base BOARD.json")
        };
        let intrinsics = CameraIntrinsics::from_json_file(intrinsics_path)
            .with_context(|| format!("reading the intrinsics {}", intrinsics_path.display()))?;
        let text = std::fs::read_to_string(board_path)
            .with_context(|| format!("cannot read the board file {}", board_path.display()))?;
        let board =
            BoardBase::from_json_str(&text, &board_path.display().to_string(), args.chessboard.len())?;
        let pattern = ChessboardPattern {
            columns: board.columns,
            rows: board.rows,
            square_mm: board.square_mm,
        };
        let (mut camera, mut base) = (Vec::new(), Vec::new());
        for (image_path, view) in args.chessboard.iter().zip(&board.views) {
            let image = load_gray(image_path)?;
            if image.dimensions() != (intrinsics.width, intrinsics.height) {
                bail!(
                    "{} is {}x{} but the intrinsics are for {}x{}",
                    image_path.display(),
                    image.width(),
                    image.height(),
                    intrinsics.width,
                    intrinsics.height
                );
            }
            let corners =
                detect_chessboard(&image, &pattern).with_context(|| format!("{}", image_path.display()))?;
            let camera_from_board = chessboard_pose(&corners, &pattern, &intrinsics)
                .with_context(|| format!("{}", image_path.display()))?;
            // BoardBase::from_json_str has checked every index against the board.
            for (corner, b) in view
                .corners
                .iter()
                .filter_map(|&i| board.corner_board_mm(i))
                .zip(&view.base_mm)
            {
                camera.push(camera_from_board * corner);
                base.push(Point3::new(b[0], b[1], b[2]));
            }
        }
        Ok(((camera, base), intrinsics))
    }
}

#[cfg(feature = "opencv")]
mod aruco_route {
    //! `--aruco`: the marker pose for `base_from_aruco`.
    use super::CalibrateArgs;
    use anyhow::{Context, bail};
    use marus_pipeline::CameraIntrinsics;
    use marus_pipeline::calibration::detect::{ArucoDictionary, aruco_pose, detect_aruco, load_gray};
    use nalgebra::Isometry3;

    /// `camera_from_aruco` when `--aruco` is given.
    pub fn base_from_aruco_if_asked(
        args: &CalibrateArgs,
        intrinsics: Option<&CameraIntrinsics>,
    ) -> anyhow::Result<Option<Isometry3<f64>>> {
        let Some(image_path) = &args.aruco else {
            return Ok(None);
        };
        let loaded;
        let intrinsics = if let Some(k) = intrinsics {
            k
        } else {
            let Some(path) = &args.intrinsics else {
                bail!("--aruco needs --intrinsics CAMERA.json")
            };
            loaded = CameraIntrinsics::from_json_file(path)
                .with_context(|| format!("reading the intrinsics {}", path.display()))?;
            &loaded
        };
        let Some(dictionary) = ArucoDictionary::from_name(&args.aruco_dictionary) else {
            bail!(
                "unknown --aruco-dictionary {:?} (4x4_50, 5x5_100, 6x6_250, original)",
                args.aruco_dictionary
            )
        };
        let side_mm = args.aruco_side_mm.unwrap_or(f64::NAN);
        let image = load_gray(image_path)?;
        let detections =
            detect_aruco(&image, dictionary).with_context(|| format!("{}", image_path.display()))?;
        let detection = match args.aruco_id {
            Some(id) => detections.iter().find(|d| d.id == id),
            None if detections.len() == 1 => detections.first(),
            None => None,
        };
        let Some(detection) = detection else {
            bail!(
                "{}: {} marker(s) found (ids {:?}); exactly one, or the one given by --aruco-id, is needed",
                image_path.display(),
                detections.len(),
                detections.iter().map(|d| d.id).collect::<Vec<_>>()
            )
        };
        Ok(Some(
            aruco_pose(detection, side_mm, intrinsics)
                .with_context(|| format!("{}", image_path.display()))?,
        ))
    }
}
