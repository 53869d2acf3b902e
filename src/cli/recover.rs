//! `marus recover SWEEP_DIR`: rebuilds `recording.igs.mha`, `volume.mha` and `volume_uncompensated.mha`
//! of a sweep folder whose run died (killed, out of power) from the journal it left,
//! `recording.partial/`; see [`marus::session::recovery`].

use std::path::PathBuf;

use anyhow::Context as _;
use marus::runner::RunOptions;
use marus::session::recovery::recover_sweep;

use super::sweep::volume_overrides;

/// `marus recover SWEEP_DIR [--spacing MM] [--method M] [--backend B]`
#[derive(clap::Args, Debug)]
pub struct RecoverArgs {
    /// The sweep folder (`--output` of the dead `marus sweep`), holding `recording.partial/`.
    pub sweep_dir: PathBuf,
    /// Voxel spacing of the volumes, mm [default: 0.5, as `marus sweep`].
    #[arg(long)]
    pub spacing: Option<f64>,
    /// pnn | linear | vnn [default: pnn]
    #[arg(long)]
    pub method: Option<String>,
    /// auto | gpu | cpu [default: auto]
    #[arg(long)]
    pub backend: Option<String>,
}

pub fn run(args: &RecoverArgs) -> anyhow::Result<()> {
    let mut options = RunOptions::default();
    volume_overrides(args.spacing, args.method.as_deref(), args.backend.as_deref())?.apply(&mut options);
    let recovered = recover_sweep(&args.sweep_dir, &options)
        .with_context(|| format!("recovering {}", args.sweep_dir.display()))?;
    println!(
        "recovered {} frames ({} compounded, {} segment(s)) into {}",
        recovered.frames,
        recovered.compounded,
        recovered.segments,
        recovered.recording.display()
    );
    for volume in [&recovered.volume, &recovered.volume_uncompensated]
        .into_iter()
        .flatten()
    {
        println!("  wrote {}", volume.display());
    }
    if recovered.volume.is_none() {
        println!("  no frame had been compounded: no volume");
    }
    println!(
        "  the journal {} is left in place",
        args.sweep_dir.join("recording.partial").display()
    );
    Ok(())
}
