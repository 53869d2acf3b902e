//! `marus compound`: tracked sequence -> volume, with PLUS config semantics.
//!
//! Without `--config` the per-frame `ImageToReferenceTransform` (or the transform named by
//! `--image-to-reference`) places each frame; with `--config` the config's `CoordinateDefinitions`
//! complete the transform chain and its `VolumeReconstruction` parameters apply, each flag overriding
//! its PLUS counterpart. The output extent is PLUS's automatic one (as PLUS's `VolumeReconstructor`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, CompoundJob, CompoundTimings, CompounderOptions,
    Compounding, GeometrySpec, Method, ReconstructionOverrides, compound_job, plus_reconstruction,
};
use marus_engine::io::{
    PlusConfig, ReadLimits, VolumeWriteOptions, frames_from_sequence, read_plus_config, read_sequence,
    write_volume,
};

/// `marus compound --input SEQ [--config PLUS.xml] [--image-to-reference NAME] --output OUT.(mha|nrrd) ...`
#[derive(clap::Args, Debug)]
pub struct CompoundArgs {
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
    /// How MEAN accumulates: `plus` (PLUS's running mean, rounded at every step: PLUS's bytes) or
    /// `order-free` (the true weighted mean from integer sums). Default: `plus` with `--config`, else
    /// `order-free`.
    #[arg(long)]
    pub accumulation: Option<String>,
    /// auto | gpu | cpu
    #[arg(long, default_value = "auto")]
    pub backend: String,
}

/// The compounding parameters and the output-geometry rule of a PLUS config and the flags (each flag
/// overriding its PLUS counterpart). Shared with `marus live`.
pub(crate) struct Reconstruction {
    /// The PLUS config, when given.
    pub plus: Option<PlusConfig>,
    /// Compounding parameters.
    pub config: CompoundConfig,
    /// The output geometry rule.
    pub spec: GeometrySpec,
}

/// Reads `config_path` (if any) and applies the flags; see [`Reconstruction`].
pub(crate) fn reconstruction(
    config_path: Option<&Path>,
    method: Option<&str>,
    compounding: Option<&str>,
    accumulation: Option<&str>,
    fill_holes: bool,
    spacing: Option<f64>,
) -> anyhow::Result<Reconstruction> {
    let plus = config_path
        .map(|p| read_plus_config(p).with_context(|| format!("reading config {}", p.display())))
        .transpose()?;
    let reconstruction = plus.as_ref().and_then(|p| p.reconstruction.as_ref());
    if let (Some(path), None) = (config_path, reconstruction) {
        bail!("{}: no VolumeReconstruction element", path.display());
    }

    // The override rule lives in the engine so that Python's `compound_plus` applies the same one.
    let overrides = ReconstructionOverrides {
        method: method
            .map(|m| Method::parse(m).with_context(|| format!("--method {m:?}: expected pnn, linear or vnn")))
            .transpose()?,
        compounding: compounding
            .map(|c| {
                Compounding::parse(c)
                    .with_context(|| format!("--compounding {c:?}: expected mean, max or latest"))
            })
            .transpose()?,
        accumulation: accumulation
            .map(|a| {
                Accumulation::parse(a)
                    .with_context(|| format!("--accumulation {a:?}: expected plus or order-free"))
            })
            .transpose()?,
        fill_holes,
        spacing_mm: spacing,
    };
    let (config, spec) =
        plus_reconstruction(reconstruction, &overrides).with_context(|| format!("config {config_path:?}"))?;
    Ok(Reconstruction { plus, config, spec })
}

pub fn run(args: &CompoundArgs) -> anyhow::Result<()> {
    let backend = BackendChoice::parse(&args.backend)
        .with_context(|| format!("--backend {:?}: expected auto, gpu or cpu", args.backend))?;
    let Reconstruction { plus, config, spec } = reconstruction(
        args.config.as_deref(),
        args.method.as_deref(),
        args.compounding.as_deref(),
        args.accumulation.as_deref(),
        args.fill_holes,
        args.spacing,
    )?;

    let started = Instant::now();
    let sequence = read_sequence(&args.input, &ReadLimits::default())
        .with_context(|| format!("reading sequence {}", args.input.display()))?;
    let transform = args.image_to_reference.as_deref().unwrap_or("ImageToReference");
    let frames = frames_from_sequence(&sequence, plus.as_ref(), transform)
        .with_context(|| format!("placing the frames of {} with {transform}", args.input.display()))?;
    drop(sequence);

    let options = CompounderOptions {
        backend,
        ..CompounderOptions::default()
    };
    let bar = indicatif::ProgressBar::new(frames.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames ({per_sec}, eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let job = CompoundJob::new(&config, &spec, &options);
    let prepared = started.elapsed().as_secs_f64();
    let result = compound_job(&frames[..], &job, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let CompoundTimings {
        setup_s,
        insert_s,
        fill_s,
    } = result.timings;
    let seconds = insert_s + fill_s;
    let volume = &result.volume;
    let write_started = Instant::now();
    write_volume(&args.output, volume, VolumeWriteOptions::default())
        .with_context(|| format!("writing {}", args.output.display()))?;
    let write_s = write_started.elapsed().as_secs_f64();

    let stats = &result.stats;
    let used = stats.frames_accepted - stats.frames_outside;
    println!(
        "compounded {used} of {} frames ({} invalid, {} outside the volume, {} left out by SkipInterval)",
        frames.len(),
        stats.frames_skipped,
        stats.frames_outside,
        result.frames_skipped_by_interval
    );
    let g = &volume.geometry;
    println!(
        "volume {}x{}x{} voxels of {:.3}x{:.3}x{:.3} mm, origin ({:.4}, {:.4}, {:.4}) mm -> {}",
        g.dims[0],
        g.dims[1],
        g.dims[2],
        g.spacing_mm[0],
        g.spacing_mm[1],
        g.spacing_mm[2],
        g.origin_mm[0],
        g.origin_mm[1],
        g.origin_mm[2],
        args.output.display()
    );
    println!(
        "method {}, compounding {} ({} accumulation), hole filling {}, {}",
        config.method.name(),
        config.compounding.name(),
        config.accumulation.name(),
        if config.hole_filling.is_empty() {
            "off".to_string()
        } else {
            format!("{:?}", config.hole_filling)
        },
        result.backend
    );
    if stats.gathered_splats > 0 {
        // The GPU's slower PLUS-mode path: worth knowing when timing a GPU run.
        println!(
            "{} frame splats took the GPU's leader gather (their contribution lists do not fit a binding, or could exceed a software adapter's loop cap)",
            stats.gathered_splats
        );
    }
    println!(
        "{:.1} frames/s compounding ({seconds:.2} s), {:.2} s in total",
        stats.frames_accepted as f64 / seconds.max(1e-9),
        started.elapsed().as_secs_f64()
    );
    // One line for scripts (scripts/bench-vs-plus.sh): reading, placing and allocating; frame insertion (every frame compounded, the
    // backend idle), hole filling and read-back (the snapshot), the file write, and all of it.
    println!(
        "timing: prepare_s={:.6} insert_s={insert_s:.6} fill_s={fill_s:.6} write_s={write_s:.6} total_s={:.6}",
        prepared + setup_s,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
