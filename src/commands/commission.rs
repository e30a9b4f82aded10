//! `springwatch commission`: learns the plant's baseline from a healthy period with a run-up or
//! coast-down (estimator/README.md "Commissioning"; the file: configs/README.md "Baseline file").

use std::path::PathBuf;

use anyhow::{Context, bail};
use springwatch_estimator::baseline::Baseline;
use springwatch_estimator::commission::{CommissionConfig, Commissioning, FrameSource, Quantity, commission};
use springwatch_model::{ScreenModel, ScreenParams};
use springwatch_wire::ipc::DEFAULT_PREFIX;

use crate::sources::RecordingSource;

#[derive(Debug, clap::Args)]
pub struct CommissionArgs {
    /// Screen file (the nominal model); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    /// Commission from this recording (`springwatch record`).
    #[arg(long, conflicts_with = "live", required_unless_present = "live")]
    pub recording: Option<PathBuf>,
    /// Commission from the running producer: record its stream (for --seconds of stream time, or
    /// until it ends), then fit. The recording is kept beside the baseline (`*.recording.csv`).
    #[arg(long)]
    pub live: bool,
    /// iceoryx2 prefix of the running pipeline (--live).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Use only the first this many seconds of the data (with --live: record this long;
    /// default 600).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Estimator settings (its `[estimator]` table), as the pipeline will run.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Where the baseline goes.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &CommissionArgs) -> anyhow::Result<()> {
    let screen = super::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
    let cfg = crate::pipeline::PipelineConfig::load_or_default(args.config.as_deref())?.estimator;
    if let Some(s) = args.seconds
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--seconds must be a positive number of seconds");
    }
    let mut source = if args.live {
        let rec = crate::sources::live_recording_path(&args.out);
        let stream_s = args.seconds.unwrap_or(600.0);
        eprintln!(
            "commissioning live: recording {stream_s} s of the stream into {}",
            rec.display()
        );
        super::record::record_live(
            &screen,
            &args.prefix,
            &rec,
            super::record::LiveStop {
                frames: None,
                stream_s: Some(stream_s),
                idle_timeout_s: 10.0,
            },
        )?;
        RecordingSource {
            path: rec,
            until_s: None,
        }
    } else {
        let Some(path) = args.recording.clone() else {
            bail!("give --recording FILE or --live");
        };
        RecordingSource {
            path,
            until_s: args.seconds,
        }
    };
    let (baseline, com) = commission(&screen, cfg, CommissionConfig::default(), &mut source)
        .with_context(|| format!("commissioning from {}", source.describe()))?;
    baseline
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        println!("{}", serde_json::to_string(&report_json(&screen, &baseline, &com))?);
    } else {
        print_report(&screen, &baseline, &com);
        println!("baseline written to {}", args.out.display());
    }
    Ok(())
}

/// Every fitted quantity, how well the data determined it, and the reference.
pub fn report_json(screen: &ScreenParams, b: &Baseline, com: &Commissioning) -> serde_json::Value {
    let model = ScreenModel::new(screen);
    let layout = springwatch_estimator::ParamLayout::new(&model);
    let q: Vec<serde_json::Value> = com
        .fit
        .quantities(&model, &layout)
        .iter()
        .map(|d| {
            serde_json::json!({"name": d.name, "value": d.value, "sigma": d.sigma, "prior_sigma": d.prior_sigma,
                "unit": d.unit, "determined": d.determined()})
        })
        .collect();
    serde_json::json!({
        "screen": b.screen,
        "data": b.data,
        "quantities": q,
        "reference": b.reference,
    })
}

pub fn print_report(screen: &ScreenParams, b: &Baseline, com: &Commissioning) {
    let model = ScreenModel::new(screen);
    let layout = springwatch_estimator::ParamLayout::new(&model);
    let d = &b.data;
    println!(
        "commissioned {} from {}: {:.0} s of data ({:.0} s steady, {} run-up/coast-down), {} iterations",
        b.screen, d.source, d.duration_s, d.steady_s, d.transients, d.iterations
    );
    println!(
        "  rigid-body residual of the twelve channels: {:.2e} of the signal before, {:.2e} after calibration",
        d.rigid_residual_rel_before, d.rigid_residual_rel_after
    );
    println!(
        "  {:<24} {:>14} {:>12} {:>12}  determined",
        "quantity", "value", "σ", "prior σ"
    );
    for q in com.fit.quantities(&model, &layout) {
        println!(
            "  {:<24} {:>14.6} {:>12.3e} {:>12.3e}  {}",
            format!("{} {}", q.name, if q.unit.is_empty() { "" } else { q.unit }).trim(),
            q.value,
            q.sigma,
            q.prior_sigma,
            match (q.determined(), q.quantity) {
                (true, _) => "yes",
                (false, Quantity::ExciterOrder { .. }) => "no: near its prior of none",
                (false, _) => "no: kept at the screen file's value",
            }
        );
    }
    println!("  reference (the commissioned estimator at the end of the data; the fit over all of it):");
    for g in &b.reference.group {
        println!(
            "    {:<10} {:>12.0} ± {:>8.0} N/m   fit {:>12.0} ± {:>8.0}",
            g.group, g.stiffness_n_per_m, g.sigma_n_per_m, g.fit_stiffness_n_per_m, g.fit_sigma_n_per_m
        );
    }
    println!(
        "    mass       {:>12.1} ± {:>8.1} kg",
        b.reference.mass_kg, b.reference.mass_sigma_kg
    );
}
