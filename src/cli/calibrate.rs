//! `marus calibrate`: hand-eye calibration (`base_from_camera`) from paired points.

use std::path::PathBuf;

/// `marus calibrate --pairs PAIRS.json --output CALIB.json`
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `{"camera_mm": [...], "base_mm": [...]}`
    #[arg(long)]
    pub pairs: Option<PathBuf>,
    /// Output JSON: `base_from_camera` (row-major 4x4) and per-point residuals.
    #[arg(long)]
    pub output: PathBuf,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`marus calibrate` is not built yet (issue 3): {args:?}")
}
