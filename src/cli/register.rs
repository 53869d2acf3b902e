//! `marus register`: marker positions before/after a motion -> `after_from_before` and a resume decision.
//!
//! `MARKERS.json`: `{"before_mm": [[x,y,z],...], "after_mm": [[x,y,z],...]}` (same markers, same order, at
//! least 4), optionally `"path_mm"` (the remaining sweep path in the before frame), `"marker_sd_mm": [across,
//! along]` (default `[0.7, 1.5]`), `"frames_averaged"` (default 1) and `"method"` (`"robust"` or `"paper"`).
//!
//! `RESULT.json`: `after_from_before` (16 numbers, row-major 4x4), `e_mc_mm` (robust: the RMS leave-one-out
//! residual of the retained markers; paper: Eq. 6 on the last marker), `decision` (`"resume"` | `"abort"`),
//! `excluded_markers`, `expected_path_error_mm` (RMS target registration error over `path_mm`, or over the
//! retained markers' positions without a path: `"expected_error_over"` says which), plus `e_mc_paper_mm`,
//! `e_mc_max_mm`, `marker_errors_mm`, `expected_path_error_max_mm`, `consistent`, `method`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use marus_pipeline::calibration::to_points;
use marus_pipeline::registration::{
    MarkerNoise, MarkersFile, RegistrationFile, RegistrationMethod, RegistrationParams, register_markers,
};

/// `marus register --input MARKERS.json --output RESULT.json`
#[derive(clap::Args, Debug)]
pub struct RegisterArgs {
    /// `{"before_mm": [[x,y,z],...], "after_mm": [[x,y,z],...]}`
    #[arg(long)]
    pub input: PathBuf,
    /// Result JSON.
    #[arg(long)]
    pub output: PathBuf,
    /// Re-registration method (overrides `"method"` in the input): `robust` (default) or `paper`.
    #[arg(long, value_parser = ["robust", "paper"])]
    pub method: Option<String>,
}

/// Frames averaged per position: more than this is not a plausible still window.
const MAX_FRAMES_AVERAGED: usize = 100_000;

pub fn run(args: &RegisterArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.input)
        .with_context(|| format!("cannot read the marker file {}", args.input.display()))?;
    let file: MarkersFile = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a valid MARKERS.json", args.input.display()))?;
    let input = args.input.display();
    let method = match args.method.as_deref() {
        Some("paper") => RegistrationMethod::Paper,
        Some(_) => RegistrationMethod::Robust,
        None => file.method.unwrap_or_default(),
    };
    let mut params = RegistrationParams {
        method,
        ..RegistrationParams::default()
    };
    if let Some([across, along]) = file.marker_sd_mm {
        if !(across.is_finite() && along.is_finite() && across > 0.0 && along > 0.0) {
            bail!("{input}: \"marker_sd_mm\" must be two positive numbers (mm), got [{across}, {along}]");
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
        bail!("{input}: \"frames_averaged\" must be between 1 and {MAX_FRAMES_AVERAGED}, got {frames}");
    }
    params.noise_before.frames_averaged = file.frames_averaged.unwrap_or(1);
    params.noise_after = params.noise_before;
    if file.before_mm.len() != file.after_mm.len() {
        bail!(
            "{input}: \"before_mm\" has {} markers but \"after_mm\" has {}; the same markers in the same order are needed",
            file.before_mm.len(),
            file.after_mm.len()
        );
    }
    let before = to_points(&file.before_mm);
    let after = to_points(&file.after_mm);
    let path = file.path_mm.as_deref().map(to_points);
    let registration =
        register_markers(&before, &after, path.as_deref(), &params).with_context(|| format!("{input}"))?;
    let over_path = path.as_ref().is_some_and(|p| !p.is_empty());
    let result = RegistrationFile::from_registration(&registration, over_path);
    let json = serde_json::to_string_pretty(&result).context("serialising the result")?;
    std::fs::write(&args.output, json + "\n")
        .with_context(|| format!("cannot write the result {}", args.output.display()))?;
    println!(
        "{}: e_mc {:.2} mm, expected path error {:.2} mm, excluded markers {:?} -> {}",
        match registration.method {
            RegistrationMethod::Paper => "paper",
            RegistrationMethod::Robust => "robust",
        },
        registration.e_mc_mm,
        registration.expected_path_error_mm,
        registration.excluded_markers,
        match registration.decision {
            marus_pipeline::registration::Decision::Resume => "resume",
            marus_pipeline::registration::Decision::Abort => "abort",
        }
    );
    Ok(())
}
