//! Helpers shared by the end-to-end tests in `tests/` (each uses it with `mod support;`): running the
//! `marus` binary, temporary folders, reading volumes and counting the voxels two volumes differ in,
//! the JSON shapes the CLI reads and writes (points, row-major matrices), a short twin scenario, and
//! untrusted 3D Slicer viewers for a served `marus live`.

// Every test binary compiles this module whole and uses only part of it.
#![allow(dead_code)]

pub mod untrusted_viewers;

use std::path::Path;
use std::process::{Command, Output};

use marus_drivers::sim::Scenario;
use marus_drivers::sim::scenario::MotionSpec;
use marus_engine::Volume;
use marus_engine::io::{ReadLimits, read_volume};
use nalgebra::{Isometry3, Matrix4, Point3};
use serde_json::{Value, json};

/// The `marus` binary Cargo built for this test run, ready for arguments.
pub fn marus_command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_marus"))
}

/// Runs `marus ARGS` to the end; the caller checks its status and output.
pub fn marus(args: &[&str]) -> Output {
    marus_command()
        .args(args)
        .output()
        .expect("the marus binary starts")
}

/// What a run printed: its stdout, then its stderr.
pub fn printed(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// A temporary folder whose name starts with `prefix`, so that a sweep's files can be told apart while
/// a test runs.
pub fn temp_dir(prefix: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(prefix)
        .tempdir()
        .expect("a temporary folder can be made")
}

/// The volume in `path` (`.mha`, `.nrrd`, ...), read with the default limits.
pub fn volume(path: &Path) -> Volume {
    read_volume(path, &ReadLimits::default())
        .unwrap_or_else(|e| panic!("{} is not a readable volume: {e}", path.display()))
}

/// Voxels that differ, and the largest difference in grey levels; the caller compares the grids.
pub fn voxel_difference(a: &Volume, b: &Volume) -> (usize, u8) {
    a.voxels
        .iter()
        .zip(&b.voxels)
        .filter(|(x, y)| x != y)
        .fold((0, 0), |(n, m), (x, y)| (n + 1, m.max(x.abs_diff(*y))))
}

/// Points as the CLI's JSON files hold them: `[[x, y, z], ...]` in mm.
pub fn points_json(points: &[Point3<f64>]) -> Value {
    Value::Array(points.iter().map(|p| json!([p.x, p.y, p.z])).collect())
}

/// The rigid transform the CLI writes under `key`: 16 numbers, row-major.
pub fn isometry(result: &Value, key: &str) -> Isometry3<f64> {
    let values: Vec<f64> = result[key]
        .as_array()
        .unwrap_or_else(|| panic!("`{key}` is not an array: {result}"))
        .iter()
        .map(|v| v.as_f64().expect("a number"))
        .collect();
    assert_eq!(values.len(), 16, "`{key}`");
    nalgebra::try_convert(Matrix4::from_row_slice(&values)).expect("a rigid transform")
}

/// A short twin sweep: a 100 mm line at 20 mm/s, five markers, one 30 mm translation halfway. It keeps a
/// debug test's sweep within a minute or two on two cores.
pub fn short_scenario() -> Scenario {
    let mut scenario = Scenario::default();
    scenario.line.points_xy_mm = vec![[-50.0, -3.0], [0.0, 2.0], [50.0, 3.0]];
    scenario.markers.points_xy_mm = vec![
        [-65.0, -3.0],
        [65.0, 3.0],
        [-60.0, 40.0],
        [20.0, -42.0],
        [90.0, 38.0],
    ];
    scenario.sweep.speed_mm_s = 20.0;
    scenario.motions = vec![MotionSpec {
        at_progress: 0.5,
        translate_mm: [0.0, 30.0, 0.0],
        duration_s: 1.0,
        ..MotionSpec::default()
    }];
    scenario
}
