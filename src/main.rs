use clap::{Parser, Subcommand};
use springwatch::commands;

/// springwatch: spring-failure monitor for mining vibrating screens.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Steady-state single amplitudes of a screen at its rated point.
    Steady(commands::steady::SteadyArgs),
    /// The paper's published figures beside this model.
    Reproduce(commands::reproduce::ReproduceArgs),
    /// Simulation and estimator in one process, scored against the ground truth.
    Evaluate(commands::evaluate::EvaluateArgs),
    /// Record the frame stream into a CSV file (replay with springwatch-producer --replay).
    Record(commands::record::RecordArgs),
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init_tracing("warn");
    let cli = Cli::parse();
    match &cli.command {
        Command::Steady(a) => commands::steady::run(a),
        Command::Reproduce(a) => commands::reproduce::run(a),
        Command::Evaluate(a) => commands::evaluate::run(a),
        Command::Record(a) => commands::record::run(a),
    }
}
