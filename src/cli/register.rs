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

use anyhow::Context;
use marus::inputs::RegisterInput;
use marus_pipeline::registration::{RegistrationFile, RegistrationMethod, register_markers};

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

pub fn run(args: &RegisterArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.input)
        .with_context(|| format!("cannot read the marker file {}", args.input.display()))?;
    let input = args.input.display();
    let RegisterInput {
        before_mm: before,
        after_mm: after,
        path_mm: path,
        params,
    } = RegisterInput::from_json_str(&text, &input.to_string(), args.method.as_deref())?;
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
