//! `marus experiment motion [--trials 10] [--seed 1] [--scenario FILE] --output DIR`: the paper's
//! movement-compensation experiment on the digital twin (see `marus::experiment` for the
//! protocol). DIR gets `experiment.json` (every trial and the summary) and `experiment.md` (the tables
//! beside the paper's numbers); the tables are printed too.

use std::path::PathBuf;

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use marus::experiment::{MotionExperimentOptions, markdown_tables, run_motion_experiment, write_outputs};
use marus_drivers::sim::Scenario;

/// `marus experiment <EXPERIMENT>`
#[derive(clap::Args, Debug)]
pub struct ExperimentArgs {
    /// Which experiment.
    #[command(subcommand)]
    pub experiment: Experiment,
}

/// The experiments.
#[derive(clap::Subcommand, Debug)]
pub enum Experiment {
    /// Paper Sec. III-B: translations of 50-200 mm and rotations of 10-40 degrees, `e_mc` and true errors.
    Motion(MotionArgs),
}

/// `marus experiment motion`
#[derive(clap::Args, Debug)]
pub struct MotionArgs {
    /// Independent trials per magnitude (the paper: 10).
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Seed of the motion draws and the marker noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Scenario file for the scene (default: the README's example scene); its `[[motion]]`s are ignored.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Output folder (experiment.json, experiment.md).
    #[arg(long)]
    pub output: PathBuf,
    /// No progress display and no printed table.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: &ExperimentArgs) -> anyhow::Result<()> {
    match &args.experiment {
        Experiment::Motion(motion) => run_motion(motion),
    }
}

fn run_motion(args: &MotionArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=10_000).contains(&args.trials),
        "--trials must be in 1..=10000, got {}",
        args.trials
    );
    let scenario = match &args.scenario {
        Some(path) => Scenario::from_file(path)?,
        None => Scenario::default(),
    };
    let options = MotionExperimentOptions {
        trials: args.trials,
        seed: args.seed,
        scenario,
        ..MotionExperimentOptions::default()
    };
    let total = options.trial_specs().len() as u64;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:30} {pos}/{len} trials {msg}")
            .expect("the progress template is valid"),
    );
    let experiment = run_motion_experiment(&options, &mut |trial, done, _| {
        bar.set_position(done as u64);
        let ours = trial.ours.map_or_else(
            || format!("{:?}", trial.outcome),
            |o| format!("path error {:.2} mm", o.true_path_rms_mm),
        );
        bar.set_message(format!(
            "{} {} {}: {ours}",
            trial.kind.name(),
            trial.magnitude,
            trial.kind.unit()
        ));
    })
    .context("the motion experiment failed")?;
    bar.finish_and_clear();
    let files = write_outputs(&experiment, &args.output)?;
    if !args.quiet {
        println!("{}", markdown_tables(&experiment));
        println!("wrote {} and {}", files.json.display(), files.markdown.display());
    }
    Ok(())
}
