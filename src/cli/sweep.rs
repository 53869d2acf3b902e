//! `marus sweep --scenario FILE.toml --output DIR` and `marus demo --output DIR`: the whole motion-aware
//! sweep on the digital twin, with a progress display, leaving the volumes, the recording and the report.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use marus::session::twin::{TwinOptions, run_twin_sweep};
use marus_drivers::sim::Scenario;
use marus_engine::compound::{BackendChoice, Method};

/// Options shared by `sweep` and `demo`.
#[derive(clap::Args, Debug)]
pub struct CommonArgs {
    /// Voxel spacing of the volumes, mm.
    #[arg(long, default_value_t = 0.5)]
    pub spacing: f64,
    /// pnn | linear | vnn
    #[arg(long, default_value = "pnn")]
    pub method: String,
    /// auto | gpu | cpu
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// No progress display.
    #[arg(long)]
    pub quiet: bool,
}

/// `marus sweep --scenario FILE.toml --output DIR`
#[derive(clap::Args, Debug)]
pub struct SweepArgs {
    /// Scenario file (TOML; see the README for the schema).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Output folder (volume.mha, volume_uncompensated.mha, recording.igs.mha, report.json, report.html).
    #[arg(long)]
    pub output: PathBuf,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `marus demo --output DIR`
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output folder (volume.mha, volume_uncompensated.mha, recording.igs.mha, report.json, report.html).
    #[arg(long, default_value = "marus-demo")]
    pub output: PathBuf,
    /// Shared options.
    #[command(flatten)]
    pub common: CommonArgs,
}

pub fn run_sweep(args: &SweepArgs) -> anyhow::Result<()> {
    let scenario = Scenario::from_file(&args.scenario)?;
    run(scenario, &args.output, &args.common)
}

pub fn run_demo(args: &DemoArgs) -> anyhow::Result<()> {
    run(Scenario::builtin_demo(), &args.output, &args.common)
}

fn twin_options(common: &CommonArgs) -> anyhow::Result<TwinOptions> {
    let method = Method::parse(&common.method)
        .with_context(|| format!("unknown --method '{}': use pnn, linear or vnn", common.method))?;
    let backend = BackendChoice::parse(&common.backend)
        .with_context(|| format!("unknown --backend '{}': use auto, gpu or cpu", common.backend))?;
    anyhow::ensure!(
        common.spacing.is_finite() && common.spacing >= 0.1,
        "--spacing must be at least 0.1 mm, got {}",
        common.spacing
    );
    Ok(TwinOptions {
        spacing_mm: common.spacing,
        method,
        backend,
        ..TwinOptions::default()
    })
}

fn run(scenario: Scenario, output: &Path, common: &CommonArgs) -> anyhow::Result<()> {
    let options = twin_options(common)?;
    let bar = if common.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {percent:>3}% {msg}")
            .expect("the progress template is valid"),
    );
    let mut last_update = f64::NEG_INFINITY;
    let mut progress = |controller: &marus::controller::SweepController, now_s: f64| {
        if now_s - last_update >= 0.1 {
            last_update = now_s;
            let status = controller.status();
            bar.set_position((status.progress * 1000.0) as u64);
            bar.set_message(format!(
                "t = {now_s:6.1} s  {:<22} segment {}  frames {}",
                status.phase, status.segment, status.frames_compounded
            ));
        }
    };
    let sweep = run_twin_sweep(scenario, &options, output, &mut progress)?;
    let (report, files) = (sweep.report, sweep.files);
    bar.finish_and_clear();
    print_summary(&report, &files, output);
    Ok(())
}

fn print_summary(report: &marus::report::SweepReport, files: &marus::session::twin::SweepFiles, dir: &Path) {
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
    println!(
        "  trajectory error: computed {:.2} ± {:.2} mm, executed {:.2} ± {:.2} mm",
        t.computed.mean, t.computed.sd, t.executed.mean, t.executed.sd
    );
    let v = &report.vessel_centerline_error_mm;
    let fmt = |x: Option<f64>| x.map_or_else(|| "-".to_string(), |x| format!("{x:.2} mm"));
    println!(
        "  vessel centre line: compensated {}, uncompensated {}",
        fmt(v.compensated),
        fmt(v.uncompensated)
    );
    println!(
        "  compounding: {} on {}, {:.0} frames/s",
        report.compounding.backend, report.compounding.adapter, report.compounding.frames_per_s
    );
    let written: Vec<String> = [&files.volume, &files.volume_uncompensated, &files.recording]
        .into_iter()
        .flatten()
        .chain([&files.report_json, &files.report_html])
        .map(|p| {
            p.file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned())
        })
        .collect();
    println!("  wrote {} in {}", written.join(", "), dir.display());
}
