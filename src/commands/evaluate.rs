//! `springwatch evaluate`: the simulation and the estimator core in one process, scored.

use std::path::PathBuf;

use anyhow::Context;
use springwatch_producer::Scenario;

use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, FrameSource, commission};

use crate::evaluate::{Commissioned, EvalOptions, Report, evaluate};
use crate::sources::SimSource;

#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// Screen file; else the one the scenario names; else the paper's SLK3661W.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// Scenario file (configs/scenarios/*.toml).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Also write every published k_iy estimate with its window and the truth to this CSV.
    #[arg(long)]
    pub estimates_csv: Option<PathBuf>,
    /// Run commissioned with this baseline (`springwatch commission`): changes are judged
    /// against it (scored against the scenario's plant at its start).
    #[arg(long, conflicts_with = "commission_first")]
    pub baseline: Option<PathBuf>,
    /// Commission first from the scenario's first this many seconds (they must be healthy and
    /// hold a run-up or coast-down), then run commissioned over the whole scenario.
    #[arg(long)]
    pub commission_first: Option<f64>,
    /// With --commission-first: also write the baseline here.
    #[arg(long, requires = "commission_first")]
    pub baseline_out: Option<PathBuf>,
}

pub fn run(args: &EvaluateArgs) -> anyhow::Result<()> {
    let scenario =
        Scenario::load(&args.scenario).with_context(|| format!("loading scenario {}", args.scenario.display()))?;
    let screen = super::load_screen(args.screen.as_deref().or(scenario.screen.as_deref()))?;
    let mut opt = EvalOptions::default();
    if let Some(path) = &args.baseline {
        let b = Baseline::load(path)?;
        opt.baseline = Some((
            b,
            Commissioned {
                source: path.display().to_string(),
                reference_s: 0.0,
            },
        ));
    }
    if let Some(first) = args.commission_first {
        if !(first.is_finite() && first > 0.0) {
            anyhow::bail!("--commission-first must be a positive number of seconds");
        }
        let mut source = SimSource {
            screen: &screen,
            scenario: &scenario,
            until_s: first,
        };
        let (b, com) = commission(&screen, opt.estimator, CommissionConfig::default(), &mut source)
            .with_context(|| format!("commissioning from {}", source.describe()))?;
        if let Some(out) = &args.baseline_out {
            b.save(out)?;
        }
        if !args.json {
            super::commission::print_report(&screen, &b, &com);
        }
        opt.baseline = Some((
            b,
            Commissioned {
                source: source.describe(),
                reference_s: first,
            },
        ));
    }
    let ev = evaluate(&screen, &scenario, &opt)?;
    if let Some(path) = &args.estimates_csv {
        std::fs::write(path, crate::evaluate::estimates_csv(&ev))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let r = &ev.report;
    if args.json {
        println!("{}", serde_json::to_string(r)?);
        return Ok(());
    }
    print_report(r);
    Ok(())
}

/// The report as text (without `--json`).
fn print_report(r: &Report) {
    println!(
        "scenario {}: {:.1} s simulated in {:.2} s ({:.0}× real time), {} estimates, {} changes detected, {} detections set aside (impulses)",
        r.scenario,
        r.simulated_s,
        r.wall_s,
        r.real_time_factor,
        r.estimates,
        r.changes_detected,
        r.detections_set_aside
    );
    println!(
        "  {:<8} {:>14} {:>10} {:>14} {:>8}",
        "spring", "estimate N/m", "σ N/m", "truth N/m", "error"
    );
    for (name, f) in &r.final_ {
        // Why a value carries no verdict: its group's sum is what is estimated, the current
        // data could not see it change, or the data leave it open (σ above the identifiable
        // limit, or no determined reference).
        let flag = match (f.identifiable, f.grouped, f.change_unseen) {
            (true, _, _) => "",
            _ if f.sized_by_modes => {
                " (sized by the tracked modes: the current data could not show its change, the modes point to it alone; alarmed on, never cleared on)"
            }
            _ if f.modes_disagree => " (not vouched for: the tracked modes contradict the estimates)",
            (false, true, _) => " (not identifiable individually: only its group's sum is)",
            _ if f.size_pending => " (change detected, size pending the next run-up or coast-down)",
            (false, false, true) if f.loss_at_least => {
                " (a loss at least: the current data could not show a later change of it; alarmed on, never cleared on)"
            }
            (false, false, true) => " (not vouched for: the current data could not show a change of it)",
            (false, false, false) => " (not determined by the data so far)",
        };
        let change = match (f.change, f.change_sigma, f.true_change) {
            (Some(c), Some(s), Some(t)) => {
                format!(
                    "  change {:+.2} ± {:.2} % (true {:+.2} %)",
                    100.0 * c,
                    100.0 * s,
                    100.0 * t
                )
            }
            _ => String::new(),
        };
        println!(
            "  {:<8} {:>14.0} {:>10.0} {:>14.0} {:>7.2}%{}{}",
            name,
            f.estimate,
            f.sigma,
            f.truth,
            100.0 * (f.estimate - f.truth) / f.truth,
            change,
            flag
        );
    }
    println!(
        "  load mass: {:.1} ± {:.1} kg (truth {:.1} kg)",
        r.load_mass_kg.estimate, r.load_mass_kg.sigma, r.load_mass_kg.truth
    );
    for d in &r.detections {
        match d.detected_at_s {
            Some(t) => println!(
                "  {} −{:.0}% injected at {:.1} s: sized within 2 points from {:.1} s ({:.1} s later)",
                d.spring,
                100.0 * d.true_loss,
                d.injected_at_s,
                t,
                t - d.injected_at_s
            ),
            None => println!(
                "  {} −{:.0}% injected at {:.1} s: not sized",
                d.spring,
                100.0 * d.true_loss,
                d.injected_at_s
            ),
        }
    }
    println!(
        "  max false loss {:.2}%, 3σ coverage {:.3}",
        100.0 * r.max_false_loss,
        r.coverage_3sigma
    );
    let classes: Vec<String> = r
        .coverage_3sigma_by_class
        .iter()
        .map(|(class, c)| format!("{class} {:.3} ({} estimates)", c.fraction, c.estimates))
        .collect();
    println!(
        "  3σ coverage of identifiable estimates by class: {}",
        classes.join(", ")
    );
    let open: Vec<String> = r
        .open_directions
        .iter()
        .map(|o| format!("{} (λ {:.2e})", o.direction, o.relative_information))
        .collect();
    println!(
        "  left open by the screen's geometry (K carries little or nothing on them; their springs are published as one sum): {}",
        if open.is_empty() {
            "none".to_string()
        } else {
            open.join(", ")
        }
    );
    match &r.commissioned {
        Some(c) => println!(
            "  commissioned: baseline from {} (plant at {:.0} s)",
            c.source, c.reference_s
        ),
        None => println!("  not commissioned"),
    }
    if r.alarms.is_empty() {
        println!("  alarms: none");
    }
    for a in &r.alarms {
        match a.cleared_at_s {
            Some(c) => println!(
                "  alarm {} ({}) raised at {:.1} s, cleared at {:.1} s",
                a.source, a.priority, a.raised_at_s, c
            ),
            None => println!(
                "  alarm {} ({}) raised at {:.1} s, still active",
                a.source, a.priority, a.raised_at_s
            ),
        }
    }
    for n in &r.notices {
        match n.cleared_at_s {
            Some(c) => println!("  notice {} from {:.1} s to {:.1} s", n.source, n.raised_at_s, c),
            None => println!("  notice {} from {:.1} s, still active", n.source, n.raised_at_s),
        }
    }
    println!(
        "  flagged channels: {}",
        if r.flagged_channels.is_empty() {
            "none".to_string()
        } else {
            r.flagged_channels.join(", ")
        }
    );
    print_modes(r);
}

/// The tracked suspension modes beside the plant's, and whether they agree with the estimates.
fn print_modes(r: &Report) {
    if r.modes.iter().all(|m| m.windows == 0) {
        println!("  suspension modes: not tracked (no full window of steady ambient response)");
        return;
    }
    let c = &r.modes_check;
    println!(
        "  modes against the spring estimates: {} (χ² {:.1}, threshold {:.1}){}",
        c.state,
        c.statistic,
        c.threshold,
        match c.first_disagreed_s {
            Some(t) => format!(
                "; disagreed first at {t:.1} s, in {} estimates",
                c.disagreeing_estimates
            ),
            None => String::new(),
        }
    );
    for (when, suspect) in [("first", &c.first_suspect), ("last", &c.last_suspect)] {
        if let Some(s) = suspect {
            println!(
                "    the departure points to {} ({when} at {:.1} s): {:+.1} ± {:.1} % explains it{}",
                s.springs,
                s.at_s,
                100.0 * s.change,
                100.0 * s.sigma,
                if s.alternatives.is_empty() {
                    String::new()
                } else {
                    format!("; the modes cannot tell it from {}", s.alternatives.join(", "))
                }
            );
        }
    }
    println!("  suspension modes (last window; 3σ coverage over all windows):");
    for m in &r.modes {
        if !m.tracked {
            println!(
                "    {:<6} not tracked: damped too heavily for its ambient response, or above 0.35× the modal rate (plant {:.4} Hz, ζ {:.3})",
                m.name, m.truth_freq_hz, m.truth_damping
            );
        } else if m.identified {
            println!(
                "    {:<6} {:.4} ± {:.4} Hz (plant {:.4}, the estimates predict {:.4}), ζ {:.4} ± {:.4} (plant {:.4}); {}",
                m.name,
                m.freq_hz,
                m.sigma_hz,
                m.truth_freq_hz,
                m.predicted_freq_hz,
                m.damping,
                m.sigma_damping,
                m.truth_damping,
                windows_text(m)
            );
        } else {
            println!(
                "    {:<6} not identified in the last window (plant {:.4} Hz); {}",
                m.name,
                m.truth_freq_hz,
                windows_text(m)
            );
        }
    }
}

/// A mode's windows: how many (and across a change of the plant), their coverage, and the
/// scatter of those in one state against Au's floor.
fn windows_text(m: &crate::evaluate::ModeReport) -> String {
    format!(
        "{} windows ({} across a change), coverage {}, rms error {}× Au's floor",
        m.windows,
        m.windows_straddling_change,
        coverage_text(m.coverage_3sigma),
        m.rms_error_over_au_floor
            .map(|r| format!("{r:.2}"))
            .unwrap_or_else(|| "–".to_string())
    )
}

/// A coverage fraction, or "–" where nothing was published to cover.
fn coverage_text(c: Option<f64>) -> String {
    c.map(|v| format!("{v:.3}")).unwrap_or_else(|| "–".to_string())
}
