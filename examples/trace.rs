//! Prints the published estimates of a scenario as CSV (development aid).
use springwatch::evaluate::{EvalOptions, evaluate};
use springwatch_model::ScreenParams;
use springwatch_producer::Scenario;

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let args: Vec<String> = std::env::args().collect();
    let sc = Scenario::load(std::path::Path::new(&args[1]))?;
    let screen = match &sc.screen {
        Some(p) => ScreenParams::load(p)?,
        None => ScreenParams::slk3661w(),
    };
    eprintln!("screen {} beta {}", screen.name, screen.damping.beta);
    let ev = evaluate(&screen, &sc, &EvalOptions::default())?;
    println!("t,phase,health,k1y,s1,k2y,s2,k3y,s3,k4y,s4,start2,m,sm,changes");
    for e in &ev.published {
        let r = |j: usize| {
            (
                e.springs[j].value / e.springs[j].nominal,
                e.springs[j].sigma / e.springs[j].nominal,
            )
        };
        let (a, sa) = r(1);
        let (b, sb) = r(4);
        let (c, sc) = r(7);
        let (d, sd) = r(10);
        println!(
            "{:.2},{},{:#x},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.1},{:.1},{:.1},{}",
            e.t_s,
            e.phase,
            e.health,
            a,
            sa,
            b,
            sb,
            c,
            sc,
            d,
            sd,
            e.springs[4].window_start_s,
            e.load_mass_kg.value,
            e.load_mass_kg.sigma,
            e.changes
        );
    }
    Ok(())
}
