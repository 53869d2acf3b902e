//! `marus compound`: tracked sequence -> volume, with PLUS config semantics.

use std::path::PathBuf;

/// `marus compound --input SEQ [--config PLUS.xml] [--image-to-reference NAME] --output OUT.(mha|nrrd) ...`
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Tracked sequence (`.igs.mha`, `.mha`, `.mhd`).
    #[arg(long)]
    pub input: PathBuf,
    /// PLUS XML configuration (`CoordinateDefinitions` + `VolumeReconstruction`); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Name of the image-to-reference transform (default `ImageToReference`).
    #[arg(long)]
    pub image_to_reference: Option<String>,
    /// Output volume (`.mha`, `.mhd` or `.nrrd`).
    #[arg(long)]
    pub output: PathBuf,
    /// Isotropic voxel spacing, mm.
    #[arg(long)]
    pub spacing: Option<f64>,
    /// pnn | linear | vnn
    #[arg(long)]
    pub method: Option<String>,
    /// mean | max | latest
    #[arg(long)]
    pub compounding: Option<String>,
    /// Fill holes after splatting.
    #[arg(long)]
    pub fill_holes: bool,
    /// auto | gpu | cpu
    #[arg(long, default_value = "auto")]
    pub backend: String,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`marus compound` is not built yet (issue 2): {args:?}")
}
