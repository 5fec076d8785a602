//! The `ihmpc` command line.

use clap::{Parser, Subcommand};

mod bench;
mod hopper;
mod point2d;

/// The program's version: `git describe --always --dirty` of its sources when built, or the
/// crate version where git or the checkout was missing (recorded as `run.version`).
pub const VERSION: &str = env!("IHMPC_VERSION");

/// A new run of this program (fresh id, [`VERSION`], the command line as given).
pub(crate) fn new_run() -> ihmpc::io::RunInfo {
    let command = std::env::args_os()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    ihmpc::io::RunInfo::new(VERSION, command)
}

/// Infinite-horizon model predictive control for periodic tasks with contacts.
#[derive(Parser, Debug)]
#[command(name = "ihmpc", version = VERSION, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Micro-benchmarks (JSON on stdout).
    Bench(bench::BenchArgs),
    /// The 2D problem of §VII-A: MDP ground truth, limit cycle and policy maps (Fig. 3).
    Point2d(point2d::Point2dArgs),
    /// The planar hopper (paper §VII-B): model, step, draw, run, offline, live; with `--out DIR`
    /// alone, the whole experiment.
    Hopper(hopper::HopperArgs),
}

/// Parse the command line and run it.
pub fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Bench(a) => bench::run(a),
        Command::Point2d(args) => point2d::run_point2d(args),
        Command::Hopper(a) => hopper::run(a),
    }
}
