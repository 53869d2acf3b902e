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
    Compound(cli::compound::CompoundArgs),
    /// Plan a sweep from one RGB-D + IR camera frame: the drawn line, its normals, the probe poses.
    Plan(cli::plan::PlanArgs),
    /// Re-register the object from marker positions before and after a motion.
    Register(cli::register::RegisterArgs),
    /// Hand-eye calibration: `base_from_camera` from paired points.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Run a motion-aware sweep on the digital twin from a scenario file.
    Sweep(cli::sweep::SweepArgs),
    /// Run the built-in demo sweep (one large object motion) on the digital twin.
    Demo(cli::sweep::DemoArgs),
    /// Compound a live PLUS Server / SUPRA OpenIGTLink stream; optionally serve it to 3D Slicer.
    Live(cli::live::LiveArgs),
    /// Rebuild the recording and the volumes of a sweep folder whose run died, from its journal.
    Recover(cli::recover::RecoverArgs),
    /// Run one of the paper's experiments on the digital twin (`motion`: Sec. III-B).
    Experiment(cli::experiment::ExperimentArgs),
    /// Compound many recordings with many settings (a study file), restartable; rows in results.csv.
    Study(cli::study::StudyArgs),
}

/// Mesa's Vulkan device-selection layer (loaded implicitly with lavapipe) tries to reach a Wayland
/// display and prints "`XDG_RUNTIME_DIR` is invalid" on every headless machine, once per wgpu instance.
/// marus picks its adapter itself, so the layer is turned off there unless the user set it up.
#[allow(unsafe_code)]
fn quiet_headless_vulkan() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() && std::env::var_os("NODEVICE_SELECT").is_none() {
        // SAFETY: called first thing in `main`, before any thread exists, so nothing reads the
        // environment concurrently.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

fn main() -> anyhow::Result<()> {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    match cli.command {
        Command::Compound(args) => cli::compound::run(&args),
        Command::Plan(args) => cli::plan::run(&args),
        Command::Register(args) => cli::register::run(&args),
        Command::Calibrate(args) => cli::calibrate::run(&args),
        Command::Sweep(args) => cli::sweep::run_sweep(&args),
        Command::Demo(args) => cli::sweep::run_demo(&args),
        Command::Live(args) => cli::live::run(&args),
        Command::Recover(args) => cli::recover::run(&args),
        Command::Experiment(args) => cli::experiment::run(&args),
        Command::Study(args) => cli::study::run(&args),
    }
}
