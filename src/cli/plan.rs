//! `marus plan`: one RGB-D + IR frame -> sweep plan (trajectory, markers, key points, probe poses).

use std::path::PathBuf;

/// `marus plan --rgb RGB.png --depth DEPTH.png --ir IR.png --intrinsics CAMERA.json --output PLAN.json [--step MM]`
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Colour image (8-bit RGB PNG).
    #[arg(long)]
    pub rgb: PathBuf,
    /// Depth registered to colour (16-bit PNG, millimetres, 0 = no reading).
    #[arg(long)]
    pub depth: PathBuf,
    /// Infrared image registered to colour (8- or 16-bit PNG).
    #[arg(long)]
    pub ir: PathBuf,
    /// Camera intrinsics JSON.
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Output plan JSON.
    #[arg(long)]
    pub output: PathBuf,
    /// Step between probe poses along the path, mm.
    #[arg(long)]
    pub step: Option<f64>,
    /// Draw the detected line, seed points, key points and markers on the colour image.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`marus plan` is not built yet (issue 3): {args:?}")
}
