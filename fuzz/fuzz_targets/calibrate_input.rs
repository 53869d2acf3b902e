//! `marus calibrate`'s inputs: PAIRS.json (`inputs::parse_pairs_json`) and BOARD.json
//! (`inputs::BoardBase::from_json_str`, for one and for two chessboard images), then what the command
//! computes on them: `calibrate_hand_eye` with the default `--outlier-floor-mm` (`inputs::robust_params`)
//! and the CALIB.json it writes. The board's corners stand at a fixed camera pose in place of the
//! detected one (detection needs OpenCV and images). Property: nothing panics.
#![no_main]

use libfuzzer_sys::fuzz_target;
use marus::inputs::{BoardBase, parse_pairs_json, robust_params};
use marus_pipeline::calibration::{CalibrationFile, calibrate_hand_eye};
use nalgebra::{Isometry3, Point3, Vector3};

mod common;

fn seeds() -> Vec<(String, Vec<u8>)> {
    let camera = [
        [0.0, 0.0, 700.0],
        [80.0, 0.0, 720.0],
        [0.0, 90.0, 710.0],
        [85.0, 95.0, 760.0],
        [40.0, 45.0, 690.0],
    ];
    let base: Vec<[f64; 3]> = camera
        .iter()
        .map(|p| [p[1] + 300.0, -p[0], 900.0 - p[2]])
        .collect();
    let pairs = format!(
        "{{\"camera_mm\": {}, \"base_mm\": {}}}",
        serde_json::to_string(&camera).unwrap_or_default(),
        serde_json::to_string(&base).unwrap_or_default()
    );
    let board = r#"{"columns": 9, "rows": 6, "square_mm": 25.0, "views": [{"corners": [0, 8, 45, 53], "base_mm": [[300, 0, 0], [300, 200, 0], [425, 0, 0], [425, 200, 1]]}]}"#;
    vec![
        ("pairs.json".into(), pairs.into_bytes()),
        ("board.json".into(), board.as_bytes().to_vec()),
    ]
}

fn calibrate(camera: &[Point3<f64>], base: &[Point3<f64>]) {
    let Ok(params) = robust_params(1.0) else { return };
    if let Ok(calibration) = calibrate_hand_eye(camera, base, &params) {
        let _ = serde_json::to_string_pretty(&CalibrationFile::from_calibration(&calibration));
    }
}

fuzz_target!(init: common::write_seeds_if_asked(seeds), |data: &[u8]| {
    let Some(text) = common::text(data) else { return };
    if let Ok((camera, base)) = parse_pairs_json(text, "PAIRS.json") {
        calibrate(&camera, &base);
    }
    let camera_from_board = Isometry3::new(Vector3::new(-100.0, -60.0, 700.0), Vector3::new(0.1, -0.2, 0.05));
    for images in [1, 2] {
        let Ok(board) = BoardBase::from_json_str(text, "BOARD.json", images) else { continue };
        let (mut camera, mut base) = (Vec::new(), Vec::new());
        for view in &board.views {
            for (corner, b) in view.corners.iter().filter_map(|&i| board.corner_board_mm(i)).zip(&view.base_mm) {
                camera.push(camera_from_board * corner);
                base.push(Point3::new(b[0], b[1], b[2]));
            }
        }
        calibrate(&camera, &base);
    }
});
