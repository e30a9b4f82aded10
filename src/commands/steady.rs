//! `springwatch steady`: the steady-state single amplitudes of a screen at its rated point.

use std::path::PathBuf;

use anyhow::{Context, bail};
use serde::Serialize;
use springwatch_model::{OperatingPoint, ScreenModel, SpringId, steady_state};

#[derive(Debug, clap::Args)]
pub struct SteadyArgs {
    /// Screen file (TOML); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Print exactly one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Apply a spring failure: `k1y=0.7` sets k1y to 0.7 × nominal. Repeatable.
    #[arg(long = "spring", value_name = "SPRING=FACTOR", value_parser = parse_spring_factor)]
    pub springs: Vec<(SpringId, f64)>,
}

/// Parses `k1y=0.7`.
pub fn parse_spring_factor(s: &str) -> Result<(SpringId, f64), String> {
    let (name, factor) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected SPRING=FACTOR, e.g. k1y=0.7"))?;
    let spring: SpringId = name.trim().parse().map_err(|e| format!("{e}"))?;
    let factor: f64 = factor
        .trim()
        .parse()
        .map_err(|_| format!("`{factor}`: the factor must be a number"))?;
    if !(factor.is_finite() && factor >= 0.0) {
        return Err(format!(
            "`{factor}`: the factor must be a finite number >= 0 (fraction of nominal)"
        ));
    }
    Ok((spring, factor))
}

#[derive(Debug, Serialize)]
struct DofJson {
    x: f64,
    y: f64,
    z: f64,
    gamma: f64,
    phi: f64,
    theta: f64,
}

#[derive(Debug, Serialize)]
struct SupportJson {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Serialize)]
struct SteadyJson {
    dof: DofJson,
    supports: Vec<SupportJson>,
}

pub fn run(args: &SteadyArgs) -> anyhow::Result<()> {
    let screen = super::load_screen(args.screen.as_deref())?;
    let mut seen = std::collections::HashSet::new();
    for (s, _) in &args.springs {
        if !seen.insert(*s) {
            bail!("--spring {s} given twice");
        }
    }
    let screen = screen.with_spring_factors(&args.springs);
    let model = ScreenModel::new(&screen);
    let st = steady_state(&model, &OperatingPoint::rated(&model)).context("steady state")?;
    let a = st.dof_amplitudes();
    let supports = st.support_amplitudes(&model);
    if args.json {
        let out = SteadyJson {
            dof: DofJson {
                x: a[0],
                y: a[1],
                z: a[2],
                gamma: a[3],
                phi: a[4],
                theta: a[5],
            },
            supports: supports
                .iter()
                .map(|s| SupportJson {
                    x: s[0],
                    y: s[1],
                    z: s[2],
                })
                .collect(),
        };
        println!("{}", serde_json::to_string(&out)?);
        return Ok(());
    }
    println!(
        "screen {} at {:.2} rad/s, {:.3e} N{}",
        screen.name,
        screen.exciter.speed_rad_s,
        screen.exciter.force_n,
        if args.springs.is_empty() {
            String::new()
        } else {
            format!(
                ", springs {}",
                args.springs
                    .iter()
                    .map(|(s, f)| format!("{s}×{f}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        }
    );
    println!("centre of mass (single amplitudes):");
    println!(
        "  x {:>9.4} mm   y {:>9.4} mm   z {:>9.4} mm",
        a[0] * 1e3,
        a[1] * 1e3,
        a[2] * 1e3
    );
    println!("  γ {:>9.3e} rad  φ {:>9.3e} rad  θ {:>9.3e} rad", a[3], a[4], a[5]);
    println!("supports (mm):      x          y          z");
    for (i, s) in supports.iter().enumerate() {
        println!(
            "  {}          {:>9.4}  {:>9.4}  {:>9.4}",
            i + 1,
            s[0] * 1e3,
            s[1] * 1e3,
            s[2] * 1e3
        );
    }
    Ok(())
}
