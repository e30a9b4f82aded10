//! `springwatch reproduce`: the paper's published figures beside the consistent model and the
//! printed-eq-21 variant, from the steady-state solver and from a Newmark run.

use std::path::PathBuf;

use springwatch_model::DOF_NAMES;
use springwatch_model::paper::reproduce;

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Screen file; the paper's SLK3661W if omitted (the figures are the paper's).
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Print the same as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Newmark run length, s.
    #[arg(long, default_value_t = 20.0)]
    pub duration_s: f64,
    /// Newmark sample rate, Hz.
    #[arg(long, default_value_t = 10240.0)]
    pub sample_rate_hz: f64,
}

fn unit(d: usize) -> (&'static str, f64) {
    if d < 3 { ("mm", 1e3) } else { ("rad", 1.0) }
}

fn fmt(d: usize, v: f64) -> String {
    let (_, scale) = unit(d);
    if d < 3 {
        format!("{:>9.4}", v * scale)
    } else {
        format!("{:>9.3e}", v)
    }
}

pub fn run(args: &ReproduceArgs) -> anyhow::Result<()> {
    let screen = super::load_screen(args.screen.as_deref())?;
    if !(args.duration_s.is_finite() && args.duration_s >= 1.0) {
        anyhow::bail!(
            "--duration-s {}: must be at least 1 s (amplitudes are fitted over the last second)",
            args.duration_s
        );
    }
    if !(args.sample_rate_hz.is_finite() && args.sample_rate_hz > 0.0) {
        anyhow::bail!("--sample-rate-hz {}: must be > 0", args.sample_rate_hz);
    }
    let r = reproduce(&screen, args.duration_s, 1.0 / args.sample_rate_hz)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!(
        "Paper figures (Mathematics 2019, 7, 246) vs this model; Newmark: {} s from rest at dt = 1/{} s, amplitudes fitted over the last second.",
        r.newmark_duration_s, args.sample_rate_hz
    );
    for c in &r.cases {
        println!();
        println!("== {} (βz = 90°), single amplitudes", c.case);
        println!(
            "  {:<6} {:>5} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "dof", "unit", "paper", "steady", "newmark", "eq21-st", "eq21-nm"
        );
        for d in 0..6 {
            println!(
                "  {:<6} {:>5} {} {} {} {} {}",
                DOF_NAMES[d],
                unit(d).0,
                fmt(d, c.published[d]),
                fmt(d, c.consistent_steady[d]),
                fmt(d, c.consistent_newmark[d]),
                fmt(d, c.printed_eq21_steady[d]),
                fmt(d, c.printed_eq21_newmark[d]),
            );
        }
        for (dof, note) in &c.notes {
            println!("  note [{dof}]: {note}");
        }
    }
    println!();
    println!(
        "== Healthy support amplitudes at β = {:?}° (mm): MODEL.md | consistent | eq 21 as printed",
        r.supports.direction_deg
    );
    for i in 0..4 {
        let row = |a: &[[f64; 3]; 4]| format!("{:>7.3} {:>7.3} {:>7.3}", a[i][0] * 1e3, a[i][1] * 1e3, a[i][2] * 1e3);
        println!(
            "  support {}: {} | {} | {}",
            i + 1,
            row(&r.supports.model_md),
            row(&r.supports.consistent),
            row(&r.supports.printed_eq21)
        );
    }
    println!();
    println!("== Amplitude-change signs, A − A0, βz = 89°, each failed k reduced 0–30 %");
    println!("   order: x of supports 1–4 | y | z; 0 exactly zero, ~ changes sign or stays near zero");
    println!(
        "  {:<11} {:<16} {:<16} differ",
        "failure", "consistent model", "paper (Table 3)"
    );
    for s in &r.sign_table {
        println!(
            "  {:<11} {:<16} {:<16} {:>2}/12",
            s.failure, s.model, s.paper, s.disagreements
        );
    }
    println!();
    for n in &r.notes {
        println!("note: {n}");
    }
    Ok(())
}
