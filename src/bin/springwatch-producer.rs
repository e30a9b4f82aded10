//! springwatch-producer (see `springwatch::daemons`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "springwatch producer process")]
struct Cli {
    #[command(flatten)]
    args: springwatch::daemons::ProducerArgs,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init("info");
    springwatch::daemons::producer(&Cli::parse().args)
}
