//! `marus register`: marker positions before/after a motion -> `after_from_before` and a resume decision.

use std::path::PathBuf;

/// `marus register --input MARKERS.json --output RESULT.json`
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `{"before_mm": [[x,y,z],...], "after_mm": [[x,y,z],...]}`
    #[arg(long)]
    pub input: PathBuf,
    /// Result JSON.
    #[arg(long)]
    pub output: PathBuf,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`marus register` is not built yet (issue 3): {args:?}")
}
