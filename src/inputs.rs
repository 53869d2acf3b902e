//! The JSON inputs of `marus plan`, `marus register` and `marus calibrate`, parsed and checked from text.
//!
//! The CLI reads the files and hands their text here, so the checks run the same in the commands, in
//! the tests and in the fuzz targets (`fuzz/`, see FUZZING.md). Every error names the file (the
//! `origin` given) and the problem; nothing here panics on any text or number.
//!
//! - `marus plan`: CAMERA.json ([`parse_camera_json`]) and `--step` ([`planning_params`]).
//! - `marus register`: MARKERS.json ([`RegisterInput::from_json_str`]).
//! - `marus calibrate`: PAIRS.json ([`parse_pairs_json`]), `--outlier-floor-mm` ([`robust_params`]) and,
//!   for `--chessboard`, BOARD.json ([`BoardBase::from_json_str`]).

use std::path::Path;

use marus_pipeline::CameraIntrinsics;
use marus_pipeline::calibration::{PairsFile, RobustParams, to_points};
use marus_pipeline::camera::CameraError;
use marus_pipeline::planning::PlanningParams;
use marus_pipeline::registration::{MarkerNoise, MarkersFile, RegistrationMethod, RegistrationParams};
use nalgebra::Point3;

/// Largest `--step` of `marus plan`, mm (a sweep step beyond this is a typo).
pub const MAX_STEP_MM: f64 = 100.0;

/// Frames averaged per position in MARKERS.json: more than this is not a plausible still window.
pub const MAX_FRAMES_AVERAGED: usize = 100_000;

/// Most inner corners along either side of a BOARD.json chessboard (as the detector accepts).
pub const MAX_BOARD_CORNERS_PER_SIDE: u32 = 100;

/// Why an input of `plan`, `register` or `calibrate` was refused.
#[derive(Debug, thiserror::Error)]
pub enum InputError {
    /// The text is not JSON of the file's schema.
    #[error("{origin} is not a valid {schema}")]
    Json {
        /// The file (or flag) the text came from.
        origin: String,
        /// `MARKERS.json`, `PAIRS.json`, `BOARD.json`.
        schema: &'static str,
        /// What the parser said (it names the field, line and column).
        #[source]
        source: serde_json::Error,
    },
    /// CAMERA.json is malformed or has an impossible value.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// A value is parsed but not usable.
    #[error("{origin}: {reason}")]
    Invalid {
        /// The file or flag.
        origin: String,
        /// What is wrong, naming the field.
        reason: String,
    },
}

fn invalid(origin: &str, reason: String) -> InputError {
    InputError::Invalid {
        origin: origin.to_owned(),
        reason,
    }
}

fn parse<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
    schema: &'static str,
) -> Result<T, InputError> {
    serde_json::from_str(text).map_err(|source| InputError::Json {
        origin: origin.to_owned(),
        schema,
        source,
    })
}

/// CAMERA.json of `marus plan` (and of `calibrate --intrinsics`), parsed and validated; `path` names it in
/// errors.
pub fn parse_camera_json(text: &str, path: &Path) -> Result<CameraIntrinsics, InputError> {
    Ok(CameraIntrinsics::from_json_str(text, path)?)
}

/// The planning parameters of `marus plan` with `--step` (mm), if given, checked.
pub fn planning_params(step_mm: Option<f64>) -> Result<PlanningParams, InputError> {
    let mut planning = PlanningParams::default();
    if let Some(step) = step_mm {
        if !step.is_finite() || step <= 0.0 || step > MAX_STEP_MM {
            return Err(invalid(
                "--step",
                format!("must be a positive number of millimetres up to {MAX_STEP_MM}, got {step}"),
            ));
        }
        planning.step_mm = step;
    }
    Ok(planning)
}

/// MARKERS.json of `marus register`, checked and turned into what `register_markers` takes.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterInput {
    /// Marker positions before the motion, mm.
    pub before_mm: Vec<Point3<f64>>,
    /// The same markers after it, same order, mm.
    pub after_mm: Vec<Point3<f64>>,
    /// The remaining sweep path in the before frame, mm, if given.
    pub path_mm: Option<Vec<Point3<f64>>>,
    /// Method and marker noise.
    pub params: RegistrationParams,
}

impl RegisterInput {
    /// Parses and checks MARKERS.json; `method` (`--method`: `"paper"` or `"robust"`) overrides its
    /// `"method"`. The geometry (at least 4 markers, not collinear, finite) is checked by
    /// `register_markers` itself.
    pub fn from_json_str(text: &str, origin: &str, method: Option<&str>) -> Result<Self, InputError> {
        let file: MarkersFile = parse(text, origin, "MARKERS.json")?;
        let method = match method {
            Some("paper") => RegistrationMethod::Paper,
            Some("robust") => RegistrationMethod::Robust,
            Some(other) => {
                return Err(invalid(
                    "--method",
                    format!("must be `robust` or `paper`, got {other:?}"),
                ));
            }
            None => file.method.unwrap_or_default(),
        };
        let mut params = RegistrationParams {
            method,
            ..RegistrationParams::default()
        };
        if let Some([across, along]) = file.marker_sd_mm {
            if !(across.is_finite() && along.is_finite() && across > 0.0 && along > 0.0) {
                return Err(invalid(
                    origin,
                    format!("\"marker_sd_mm\" must be two positive numbers (mm), got [{across}, {along}]"),
                ));
            }
            params.noise_before = MarkerNoise {
                across_sd_mm: across,
                along_sd_mm: along,
                frames_averaged: 1,
            };
        }
        if let Some(frames) = file.frames_averaged
            && !(1..=MAX_FRAMES_AVERAGED).contains(&frames)
        {
            return Err(invalid(
                origin,
                format!("\"frames_averaged\" must be between 1 and {MAX_FRAMES_AVERAGED}, got {frames}"),
            ));
        }
        params.noise_before.frames_averaged = file.frames_averaged.unwrap_or(1);
        params.noise_after = params.noise_before;
        if file.before_mm.len() != file.after_mm.len() {
            return Err(invalid(
                origin,
                format!(
                    "\"before_mm\" has {} markers but \"after_mm\" has {}; the same markers in the same order are needed",
                    file.before_mm.len(),
                    file.after_mm.len()
                ),
            ));
        }
        Ok(Self {
            before_mm: to_points(&file.before_mm),
            after_mm: to_points(&file.after_mm),
            path_mm: file.path_mm.as_deref().map(to_points),
            params,
        })
    }
}

/// Camera-frame and base-frame positions of the same points, in pairs.
pub type PointPairs = (Vec<Point3<f64>>, Vec<Point3<f64>>);

/// PAIRS.json of `marus calibrate --pairs`, checked for pairing (the geometry is checked by
/// `calibrate_hand_eye`).
pub fn parse_pairs_json(text: &str, origin: &str) -> Result<PointPairs, InputError> {
    let file: PairsFile = parse(text, origin, "PAIRS.json")?;
    if file.camera_mm.len() != file.base_mm.len() {
        return Err(invalid(
            origin,
            format!(
                "\"camera_mm\" has {} points but \"base_mm\" has {}; the points must be paired one to one",
                file.camera_mm.len(),
                file.base_mm.len()
            ),
        ));
    }
    Ok((to_points(&file.camera_mm), to_points(&file.base_mm)))
}

/// The outlier rule of `marus calibrate` with `--outlier-floor-mm`, checked.
pub fn robust_params(outlier_floor_mm: f64) -> Result<RobustParams, InputError> {
    if !(outlier_floor_mm.is_finite() && outlier_floor_mm >= 0.0) {
        return Err(invalid(
            "--outlier-floor-mm",
            format!("must be a length >= 0, got {outlier_floor_mm}"),
        ));
    }
    Ok(RobustParams {
        floor_mm: outlier_floor_mm,
        ..RobustParams::default()
    })
}

/// BOARD.json of `marus calibrate --chessboard`: the board and, per image, the corners touched with the
/// robot's pointer tool and their base-frame positions.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardBase {
    /// Inner corners along a row.
    pub columns: u32,
    /// Inner corners along a column.
    pub rows: u32,
    /// Side of one square, mm.
    pub square_mm: f64,
    /// One view per chessboard image, in the same order.
    pub views: Vec<BoardView>,
}

/// One image's touched corners in BOARD.json.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoardView {
    /// Corner indices, `r * columns + c`.
    pub corners: Vec<usize>,
    /// Their positions in the robot base frame, mm, same order.
    pub base_mm: Vec<[f64; 3]>,
}

impl BoardBase {
    /// Parses and checks BOARD.json for `images` chessboard images: one view per image, a board the
    /// detector accepts, as many base positions as corners, every corner on the board.
    pub fn from_json_str(text: &str, origin: &str, images: usize) -> Result<Self, InputError> {
        let board: Self = parse(text, origin, "BOARD.json")?;
        if board.views.len() != images {
            return Err(invalid(
                origin,
                format!(
                    "{} views for {images} chessboard images; one view per image, in the same order",
                    board.views.len()
                ),
            ));
        }
        let sides = 2..=MAX_BOARD_CORNERS_PER_SIDE;
        if !(sides.contains(&board.columns) && sides.contains(&board.rows)) {
            return Err(invalid(
                origin,
                format!(
                    "a {} x {} board: \"columns\" and \"rows\" count inner corners, 2..={MAX_BOARD_CORNERS_PER_SIDE} each",
                    board.columns, board.rows
                ),
            ));
        }
        if !(board.square_mm.is_finite() && board.square_mm > 0.0) {
            return Err(invalid(
                origin,
                format!("\"square_mm\" must be a positive length, got {}", board.square_mm),
            ));
        }
        let corners = board.corner_count();
        for (k, view) in board.views.iter().enumerate() {
            if view.corners.len() != view.base_mm.len() {
                return Err(invalid(
                    origin,
                    format!(
                        "view {k} lists {} corners but {} base positions",
                        view.corners.len(),
                        view.base_mm.len()
                    ),
                ));
            }
            if let Some(index) = view.corners.iter().find(|&&i| i >= corners) {
                return Err(invalid(
                    origin,
                    format!(
                        "view {k}: corner {index} does not exist on a {} x {} board",
                        board.columns, board.rows
                    ),
                ));
            }
        }
        Ok(board)
    }

    /// Inner corners on the board.
    pub fn corner_count(&self) -> usize {
        self.columns as usize * self.rows as usize
    }

    /// Corner `index` (`r * columns + c`) in the board frame, mm (z = 0 on the board), as the chessboard
    /// detector numbers them; `None` off the board.
    pub fn corner_board_mm(&self, index: usize) -> Option<Point3<f64>> {
        if index >= self.corner_count() {
            return None;
        }
        let columns = self.columns as usize;
        let (r, c) = (index / columns, index % columns);
        Some(Point3::new(
            c as f64 * self.square_mm,
            r as f64 * self.square_mm,
            0.0,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(result: Result<impl std::fmt::Debug, InputError>) -> String {
        match result {
            Ok(value) => panic!("accepted: {value:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn step_must_be_a_usable_length() {
        for step in [f64::NAN, f64::INFINITY, -1.0, 0.0, MAX_STEP_MM * 1.01] {
            assert!(message(planning_params(Some(step))).contains("--step"), "{step}");
        }
        assert!((planning_params(Some(2.5)).unwrap().step_mm - 2.5).abs() < 1e-12);
        assert_eq!(planning_params(None).unwrap(), PlanningParams::default());
    }

    #[test]
    fn camera_json_names_the_file_and_the_field() {
        let path = Path::new("CAMERA.json");
        assert!(message(parse_camera_json("{", path)).contains("CAMERA.json"));
        let bad_focal = r#"{"width": 640, "height": 480, "fx": 0, "fy": 600, "cx": 320, "cy": 240}"#;
        assert!(message(parse_camera_json(bad_focal, path)).contains("`fx`"));
    }

    #[test]
    fn markers_file_checks_pairing_noise_and_frames() {
        let four = "[[0,0,0],[1,0,0],[0,1,0],[0,0,1]]";
        let case = |extra: &str, after: &str| {
            RegisterInput::from_json_str(
                &format!(r#"{{"before_mm": {four}, "after_mm": {after}{extra}}}"#),
                "M.json",
                None,
            )
        };
        assert!(message(case("", "[[0,0,0]]")).contains("\"after_mm\" has 1"));
        assert!(message(case(r#", "marker_sd_mm": [0, 1]"#, four)).contains("marker_sd_mm"));
        assert!(message(case(r#", "frames_averaged": 0"#, four)).contains("frames_averaged"));
        assert!(message(case(r#", "extra": 1"#, four)).contains("M.json is not a valid MARKERS.json"));
        let input = case(r#", "method": "paper", "frames_averaged": 4"#, four).unwrap();
        assert_eq!(input.params.method, RegistrationMethod::Paper);
        assert_eq!(input.params.noise_after.frames_averaged, 4);
        let input = RegisterInput::from_json_str(
            &format!(r#"{{"before_mm": {four}, "after_mm": {four}, "method": "paper"}}"#),
            "M.json",
            Some("robust"),
        )
        .unwrap();
        assert_eq!(input.params.method, RegistrationMethod::Robust);
    }

    #[test]
    fn pairs_must_pair_up() {
        let text = r#"{"camera_mm": [[0,0,0]], "base_mm": []}"#;
        assert!(message(parse_pairs_json(text, "P.json")).contains("paired one to one"));
        assert!(message(robust_params(f64::NAN)).contains("--outlier-floor-mm"));
        assert!(message(robust_params(-1.0)).contains("--outlier-floor-mm"));
    }

    #[test]
    fn board_checks_views_sides_squares_and_corners() {
        let board = |columns: u32, square: f64, corners: &str, base: &str| {
            format!(
                r#"{{"columns": {columns}, "rows": 6, "square_mm": {square}, "views": [{{"corners": {corners}, "base_mm": {base}}}]}}"#
            )
        };
        let good = board(9, 25.0, "[0, 53]", "[[0,0,0],[1,1,1]]");
        let parsed = BoardBase::from_json_str(&good, "B.json", 1).unwrap();
        assert_eq!(parsed.corner_board_mm(53), Some(Point3::new(200.0, 125.0, 0.0)));
        assert_eq!(parsed.corner_board_mm(54), None);
        assert!(message(BoardBase::from_json_str(&good, "B.json", 2)).contains("one view per image"));
        let cases = [
            (board(1, 25.0, "[0]", "[[0,0,0]]"), "1 x 6 board"),
            (board(9, 0.0, "[0]", "[[0,0,0]]"), "square_mm"),
            (
                board(9, 25.0, "[0, 1]", "[[0,0,0]]"),
                "lists 2 corners but 1 base positions",
            ),
            (
                board(9, 25.0, "[54]", "[[0,0,0]]"),
                "corner 54 does not exist on a 9 x 6 board",
            ),
        ];
        for (text, expected) in cases {
            let got = message(BoardBase::from_json_str(&text, "B.json", 1));
            assert!(got.starts_with("B.json") && got.contains(expected), "{got}");
        }
    }
}
