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
    /// Current alarms and their history, from the journal.
    Alarms(commands::alarms::AlarmsArgs),
    /// Acknowledge an alarm (sent to the running alarm process).
    Ack(commands::operator::OperatorArgs),
    /// Shelve an alarm for a while: `springwatch shelve k1y --for 8h`.
    Shelve(commands::operator::ShelveArgs),
    /// Unshelve an alarm.
    Unshelve(commands::operator::OperatorArgs),
    /// Take an alarm out of service.
    OutOfService(commands::operator::OperatorArgs),
    /// Return an alarm to service.
    InService(commands::operator::OperatorArgs),
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init_tracing("warn");
    let cli = Cli::parse();
    match &cli.command {
        Command::Steady(a) => commands::steady::run(a),
        Command::Reproduce(a) => commands::reproduce::run(a),
        Command::Evaluate(a) => commands::evaluate::run(a),
        Command::Record(a) => commands::record::run(a),
        Command::Alarms(a) => commands::alarms::run(a),
        Command::Ack(a) => commands::operator::ack(a),
        Command::Shelve(a) => commands::operator::shelve(a),
        Command::Unshelve(a) => commands::operator::unshelve(a),
        Command::OutOfService(a) => commands::operator::out_of_service(a),
        Command::InService(a) => commands::operator::in_service(a),
    }
}
