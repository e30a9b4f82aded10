use clap::{Parser, Subcommand};
use springwatch::commands;

/// springwatch: spring-failure monitor for mining vibrating screens.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// Without a command: the embedded demo (`springwatch run`).
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole pipeline (producer, estimator, alarm as separate processes), supervised.
    Run(commands::run::RunArgs),
    /// Steady-state single amplitudes of a screen at its rated point.
    Steady(commands::steady::SteadyArgs),
    /// The paper's published figures beside this model.
    Reproduce(commands::reproduce::ReproduceArgs),
    /// Simulation and estimator in one process, scored against the ground truth.
    Evaluate(commands::evaluate::EvaluateArgs),
    /// Record the frame stream into a CSV file (replay with springwatch-producer --replay).
    Record(commands::record::RecordArgs),
    /// Learn the plant's baseline from a healthy period with a run-up or coast-down.
    Commission(commands::commission::CommissionArgs),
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
    /// The producer process (as `springwatch-producer`).
    #[command(hide = true)]
    Producer(springwatch::daemons::ProducerArgs),
    /// The estimator process (as `springwatch-estimator`).
    #[command(hide = true)]
    Estimator(springwatch::daemons::EstimatorArgs),
    /// The alarm process (as `springwatch-alarm`).
    #[command(hide = true)]
    Alarm(springwatch::daemons::AlarmArgs),
    /// The live view (as `springwatch-hmi`).
    #[command(hide = true)]
    Hmi(springwatch::daemons::HmiArgs),
    /// A users-file entry for the HMI: the password from standard input, hashed with argon2id.
    HmiUser(commands::hmi_user::HmiUserArgs),
    /// The plant as a whole: a Sparkplug host on the broker with the HMI's plant page.
    PlantView(commands::plant_view::PlantViewArgs),
    /// An iceoryx2 config file for a prefix, so `iox2 node list` / `iox2 service list` show it.
    Iox2Config(commands::iox2_config::Iox2ConfigArgs),
    /// The Sparkplug B bridge (as `springwatch-mqtt`).
    #[command(hide = true)]
    Mqtt(springwatch::daemons::MqttArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The receiving side of a transport latency measurement (started by `bench latency`).
    #[command(hide = true)]
    BenchPeer(springwatch::latency::protocol::PeerArgs),
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Latency per hop and end to end in the pipeline, and against other transports.
    Latency(springwatch::latency::bench::LatencyArgs),
    /// N screens on this PC at real time (`run --plant`): CPU, memory, processing p99.
    Plant(springwatch::latency::scaling::PlantBenchArgs),
}

fn main() -> anyhow::Result<()> {
    // The daemons log at info; the tools only warn.
    let daemon = std::env::args()
        .nth(1)
        .is_some_and(|a| matches!(a.as_str(), "producer" | "estimator" | "alarm" | "mqtt" | "hmi"));
    springwatch::proc::init(if daemon { "info" } else { "warn" });
    let cli = Cli::parse();
    let Some(command) = &cli.command else {
        return commands::run::run(&commands::run::RunArgs::demo());
    };
    match command {
        Command::Run(a) => commands::run::run(a),
        Command::Producer(a) => springwatch::daemons::producer(a),
        Command::Estimator(a) => springwatch::daemons::estimator(a),
        Command::Alarm(a) => springwatch::daemons::alarm(a),
        Command::Mqtt(a) => springwatch::daemons::mqtt(a),
        Command::Hmi(a) => springwatch::daemons::hmi(a),
        Command::HmiUser(a) => commands::hmi_user::run(a),
        Command::PlantView(a) => commands::plant_view::run(a),
        Command::Iox2Config(a) => commands::iox2_config::run(a),
        Command::Bench(BenchCommand::Latency(a)) => springwatch::latency::bench::run(a),
        Command::Bench(BenchCommand::Plant(a)) => springwatch::latency::scaling::run(a),
        Command::BenchPeer(a) => springwatch::latency::transports::peer_main(a),
        Command::Steady(a) => commands::steady::run(a),
        Command::Reproduce(a) => commands::reproduce::run(a),
        Command::Evaluate(a) => commands::evaluate::run(a),
        Command::Record(a) => commands::record::run(a),
        Command::Commission(a) => commands::commission::run(a),
        Command::Alarms(a) => commands::alarms::run(a),
        Command::Ack(a) => commands::operator::ack(a),
        Command::Shelve(a) => commands::operator::shelve(a),
        Command::Unshelve(a) => commands::operator::unshelve(a),
        Command::OutOfService(a) => commands::operator::out_of_service(a),
        Command::InService(a) => commands::operator::in_service(a),
    }
}
