//! springwatch-estimator (see `springwatch::daemons`).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "springwatch estimator process")]
struct Cli {
    #[command(flatten)]
    args: springwatch::daemons::EstimatorArgs,
}

fn main() -> anyhow::Result<()> {
    springwatch::proc::init("info");
    springwatch::daemons::estimator(&Cli::parse().args)
}
