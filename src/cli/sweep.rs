//! `marus sweep --scenario FILE.toml --output DIR` and `marus demo --output DIR`: the whole motion-aware
//! sweep on the digital twin, with a progress display, leaving the volumes, the recording and the report
//! (and what a replay needs: `robot.jsonl`, `markers.jsonl`, `camera/`, `replay.toml`).
//! `marus sweep --config SYSTEM.toml --output DIR`: the same sweep on the devices the file names per role
//! (replay, the real robot, probe and camera, or the twin); see `docs/SYSTEM.example.toml`.
//! SIGINT or SIGTERM stops the robot and ends the sweep as `interrupted`, everything written (a second
//! one quits at once); the process then exits with 128 + the signal's number.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use marus::interrupt::{StopRequest, stop_on_signals as stop_on_signals_of_process};
use marus::runner::RunOptions;
use marus::session::system::{RunOverrides, run_system};
use marus::session::twin::{TwinOptions, run_twin_sweep};
use marus_drivers::sim::Scenario;
use marus_engine::compound::{BackendChoice, Method};

/// Options shared by `sweep` and `demo`.
#[derive(clap::Args, Debug)]
pub struct CommonArgs {
    /// Voxel spacing of the volumes, mm [default: 0.5; with --config: the file's `run.spacing_mm`].
    #[arg(long)]
    pub spacing: Option<f64>,
    /// pnn | linear | vnn [default: pnn; with --config: the file's `run.method`]
    #[arg(long)]
    pub method: Option<String>,
    /// auto | gpu | cpu [default: auto; with --config: the file's `run.backend`]
    #[arg(long)]
    pub backend: Option<String>,
    /// The vessel's lumen segmented by a learned model, an ONNX file (a U-Net: input `[1, 1, H, W]`
    /// grey / 255, output the lumen probability or logit per pixel; marus built with `--features onnx`)
    /// [default: the classical segmenter; with --config: the file's `run.segmenter_model`].
    #[arg(long, value_name = "UNET.onnx")]
    pub model: Option<PathBuf>,
    /// No progress display.
    #[arg(long)]
    pub quiet: bool,
}

/// `marus sweep --scenario FILE.toml --output DIR` or `marus sweep --config SYSTEM.toml --output DIR`
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Scenario file of the digital twin (TOML; see the README for the schema).
    #[arg(long, required_unless_present = "config", conflicts_with = "config")]
    pub scenario: Option<PathBuf>,
    /// System file: the device of each role (sim, replay or real) and the sweep settings
    /// (docs/SYSTEM.example.toml); a sweep folder's `replay.toml` re-runs that sweep offline.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output folder (`volume.mha`, `volume_uncompensated.mha`, `recording.igs.mha`, the vessel's
    /// `vessel*.mha`, `.vtk`, `.stl`, `.json`, `report.json`, `report.html`, and the replay inputs
    /// `robot.jsonl`, `markers.jsonl`, `camera/`, `replay.toml`).
    #[arg(long)]
    pub output: PathBuf,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `marus demo --output DIR`
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output folder (`volume.mha`, `volume_uncompensated.mha`, `recording.igs.mha`, the vessel's
    /// `vessel*` files, `report.json`, `report.html`, and the replay inputs).
    #[arg(long, default_value = "marus-demo")]
    pub output: PathBuf,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn run_sweep(args: &SweepArgs) -> anyhow::Result<()> {
    match (&args.scenario, &args.config) {
        (_, Some(config)) => run_configured(config, &args.output, &args.common),
        (Some(scenario), None) => run(Scenario::from_file(scenario)?, &args.output, &args.common),
        (None, None) => anyhow::bail!("give --scenario FILE.toml or --config SYSTEM.toml"),
    }
}

pub fn run_demo(args: &DemoArgs) -> anyhow::Result<()> {
    run(Scenario::builtin_demo(), &args.output, &args.common)
}

/// The command line's spacing, method and backend, checked (`None` where not given).
fn overrides(common: &CommonArgs) -> anyhow::Result<RunOverrides> {
    Ok(RunOverrides {
        segmenter_model: common.model.clone(),
        ..volume_overrides(
            common.spacing,
            common.method.as_deref(),
            common.backend.as_deref(),
        )?
    })
}

/// The `--spacing`, `--method` and `--backend` flags, checked (`None` where not given); shared with
/// `marus recover`.
pub(crate) fn volume_overrides(
    spacing: Option<f64>,
    method: Option<&str>,
    backend: Option<&str>,
) -> anyhow::Result<RunOverrides> {
    let method = method
        .map(|m| Method::parse(m).with_context(|| format!("unknown --method '{m}': use pnn, linear or vnn")))
        .transpose()?;
    let backend = backend
        .map(|b| {
            BackendChoice::parse(b).with_context(|| format!("unknown --backend '{b}': use auto, gpu or cpu"))
        })
        .transpose()?;
    if let Some(spacing) = spacing {
        anyhow::ensure!(
            spacing.is_finite() && spacing >= 0.1,
            "--spacing must be at least 0.1 mm, got {spacing}"
        );
    }
    Ok(RunOverrides {
        spacing_mm: spacing,
        method,
        backend,
        segmenter_model: None,
        stop: StopRequest::new(),
    })
}

fn twin_options(common: &CommonArgs, stop: StopRequest) -> anyhow::Result<TwinOptions> {
    let mut run = RunOptions::default();
    overrides(common)?.apply(&mut run);
    let mut options = TwinOptions::with_run(run);
    options.stop = stop;
    Ok(options)
}

/// SIGINT and SIGTERM stop the sweep instead of killing the process (see [`marus::interrupt`]).
fn stop_on_signals() -> anyhow::Result<StopRequest> {
    stop_on_signals_of_process().context("installing the SIGINT/SIGTERM handler")
}

/// An interrupted sweep has written everything, but did not finish: the process says so in its status
/// (128 + the signal's number, as a shell reports a process its signal ended).
fn exit_if_interrupted(report: &marus::report::SweepReport, stop: &StopRequest) {
    if report.outcome == "interrupted" {
        std::process::exit(stop.exit_code().unwrap_or(1));
    }
}

fn progress_bar(common: &CommonArgs) -> ProgressBar {
    let bar = if common.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {percent:>3}% {msg}")
            .expect("the progress template is valid"),
    );
    bar
}

fn run(scenario: Scenario, output: &Path, common: &CommonArgs) -> anyhow::Result<()> {
    let stop = stop_on_signals()?;
    let options = twin_options(common, stop.clone())?;
    let bar = progress_bar(common);
    let mut progress = progress_display(&bar);
    let sweep = run_twin_sweep(scenario, &options, output, &mut progress)?;
    let (report, files) = (sweep.report, sweep.files);
    bar.finish_and_clear();
    print_summary(&report, &files, output);
    exit_if_interrupted(&report, &stop);
    Ok(())
}

fn run_configured(config: &Path, output: &Path, common: &CommonArgs) -> anyhow::Result<()> {
    let mut overrides = overrides(common)?;
    overrides.stop = stop_on_signals()?;
    let bar = progress_bar(common);
    let mut progress = progress_display(&bar);
    let outcome = run_system(config, &overrides, output, &mut progress)?;
    bar.finish_and_clear();
    print_summary(&outcome.report, &outcome.files, output);
    exit_if_interrupted(&outcome.report, &overrides.stop);
    Ok(())
}

/// Updates `bar` from the controller's status (at most ten times per second of sweep time).
fn progress_display(bar: &ProgressBar) -> impl FnMut(&marus::controller::SweepController, f64) + '_ {
    let mut last_update = f64::NEG_INFINITY;
    move |controller: &marus::controller::SweepController, now_s: f64| {
        if now_s - last_update >= 0.1 {
            last_update = now_s;
            let status = controller.status();
            bar.set_position((status.progress * 1000.0) as u64);
            bar.set_message(format!(
                "t = {now_s:6.1} s  {:<22} segment {}  frames {}",
                status.phase, status.segment, status.frames_compounded
            ));
        }
    }
}

fn print_summary(
    report: &marus::report::SweepReport,
    files: &marus::session::common::SweepFiles,
    dir: &Path,
) {
    println!(
        "sweep {}{}",
        report.outcome,
        report
            .abort_reason
            .as_ref()
            .map(|r| format!(": {r}"))
            .unwrap_or_default()
    );
    println!(
        "  {} segment(s), {} frames recorded, {} compounded, {:.1} s",
        report.segments, report.frames, report.frames_compounded, report.duration_s
    );
    for warning in &report.device_warnings {
        println!("  warning: {warning}");
    }
    if report.outcome != "done" {
        for (t, note) in &report.timeline {
            println!("    {t:8.2} s  {note}");
        }
    }
    for (i, m) in report.motions.iter().enumerate() {
        println!(
            "  motion {}: {} detected at {:.2} s, stop latency {}, e_mc {}, path error {}, {}",
            i + 1,
            m.cause,
            m.detected_s,
            m.stop_latency_ms
                .map_or_else(|| "-".into(), |v| format!("{v:.0} ms")),
            m.e_mc_mm.map_or_else(|| "-".into(), |v| format!("{v:.2} mm")),
            m.path_error_mm
                .map_or_else(|| "-".into(), |v| format!("{v:.2} mm")),
            m.decision.unwrap_or("undecided")
        );
    }
    let t = &report.trajectory_error_mm;
    // Without a ground truth (real devices, replay) there is nothing to measure the path against.
    let mean_sd = |m: &marus::report::metrics::ErrorSummary| {
        if m.n == 0 {
            "- (no ground truth)".to_string()
        } else {
            format!("{:.2} ± {:.2} mm", m.mean, m.sd)
        }
    };
    println!(
        "  trajectory error: computed {}, executed {}",
        mean_sd(&t.computed),
        mean_sd(&t.executed)
    );
    let v = &report.vessel_centerline_error_mm;
    let fmt = |x: Option<f64>| x.map_or_else(|| "-".to_string(), |x| format!("{x:.2} mm"));
    println!(
        "  vessel centre line: compensated {}, uncompensated {}",
        fmt(v.compensated),
        fmt(v.uncompensated)
    );
    if let Some(model) = &report.vessel_model {
        let figures = |f: Option<&marus::report::VesselModelFigures>| {
            f.map_or_else(
                || "-".to_string(),
                |f| {
                    let truth = f.truth.map_or_else(String::new, |t| {
                        format!(
                            ", Dice {:.2}, centre line {:.2} mm",
                            t.dice, t.centerline_error_mm
                        )
                    });
                    format!(
                        "{:.0} mm long, radius {:.2} mm{truth}",
                        f.length_mm, f.mean_radius_mm
                    )
                },
            )
        };
        println!(
            "  vessel model: compensated {}; uncompensated {}",
            figures(model.compensated.as_ref()),
            figures(model.uncompensated.as_ref())
        );
    }
    println!(
        "  compounding: {} on {}, {:.0} frames/s",
        report.compounding.backend, report.compounding.adapter, report.compounding.frames_per_s
    );
    let written: Vec<String> = [&files.volume, &files.volume_uncompensated, &files.recording]
        .into_iter()
        .flatten()
        .chain(files.vessel.written.iter())
        .chain([&files.report_json, &files.report_html])
        .chain(
            files
                .replay
                .iter()
                .flat_map(|r| [&r.robot_log, &r.marker_log, &r.camera_dir, &r.config]),
        )
        .map(|p| {
            p.file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned())
        })
        .collect();
    println!("  wrote {} in {}", written.join(", "), dir.display());
}
