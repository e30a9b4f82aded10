//! springwatch-alarm (see `springwatch::daemons`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "springwatch alarm process")]
struct Cli {
    #[command(flatten)]
    args: springwatch::daemons::AlarmArgs,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init("info");
    springwatch::daemons::alarm(&Cli::parse().args)
}
