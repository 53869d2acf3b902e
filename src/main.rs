//! `marus`: the command-line interface of the motion-aware robotic ultrasound system.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "marus", version, about = "Motion-aware robotic 3D ultrasound")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {}
}
