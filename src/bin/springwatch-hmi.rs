//! springwatch-hmi (see `springwatch::daemons`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "springwatch live view: a web page served from the edge PC")]
struct Cli {
    #[command(flatten)]
    args: springwatch::daemons::HmiArgs,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init("info");
    springwatch::daemons::hmi(&Cli::parse().args)
}
