//! `marus`: the command-line interface of the motion-aware robotic ultrasound system.
//!
//! Each subcommand lives in its own module under `cli/`, with its arguments (the exact flags other
//! tools depend on) and a `run` function.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "marus", version, about = "Motion-aware robotic 3D ultrasound")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compound a tracked ultrasound sequence into a 3D volume (PLUS-compatible).
    Compound(cli::compound::Args),
    /// Plan a sweep from one RGB-D + IR camera frame: the drawn line, its normals, the probe poses.
    Plan(cli::plan::Args),
    /// Re-register the object from marker positions before and after a motion.
    Register(cli::register::Args),
    /// Hand-eye calibration: `base_from_camera` from paired points.
    Calibrate(cli::calibrate::Args),
    /// Run a motion-aware sweep on the digital twin from a scenario file.
    Sweep(cli::sweep::SweepArgs),
    /// Run the built-in demo sweep (one large object motion) on the digital twin.
    Demo(cli::sweep::DemoArgs),
    /// Compound a live PLUS Server / SUPRA OpenIGTLink stream; optionally serve it to 3D Slicer.
    Live(cli::live::Args),
    /// Run one of the paper's experiments on the digital twin (`motion`: Sec. III-B).
    Experiment(cli::experiment::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Compound(args) => cli::compound::run(&args),
        Command::Plan(args) => cli::plan::run(&args),
        Command::Register(args) => cli::register::run(&args),
        Command::Calibrate(args) => cli::calibrate::run(&args),
        Command::Sweep(args) => cli::sweep::run_sweep(&args),
        Command::Demo(args) => cli::sweep::run_demo(&args),
        Command::Live(args) => cli::live::run(&args),
        Command::Experiment(args) => cli::experiment::run(&args),
    }
}
