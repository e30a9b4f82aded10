//! springwatch-mqtt (see `springwatch::daemons`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "springwatch Sparkplug B bridge to the plant's MQTT broker")]
struct Cli {
    #[command(flatten)]
    args: springwatch::daemons::MqttArgs,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init("info");
    springwatch::daemons::mqtt(&Cli::parse().args)
}
