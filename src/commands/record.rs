//! `springwatch record`: taps the frame service into a CSV recording (replayable, and readable
//! by any tool).

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context;
use springwatch_producer::recording::RecordingWriter;
use springwatch_wire::SensorFrame;
use springwatch_wire::frame::frame_flags;
use springwatch_wire::ipc::{self, IoxResultExt, IpcSettings, ServiceNames};

use crate::args::PrefixArg;

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// Output file (CSV, one row per sample; configs/README.md "Recordings").
    #[arg(long)]
    pub out: PathBuf,
    /// Screen file (its name selects the services); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    /// This screen's name on the plant (its services, journal and Sparkplug device), when one
    /// screen file serves several screens; default: the screen file's `name`.
    #[arg(long)]
    pub screen_name: Option<String>,
    #[command(flatten)]
    pub ipc: PrefixArg,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Stop when no frame arrives for this long after the first one, s.
    #[arg(long, default_value_t = 10.0)]
    pub idle_timeout_s: f64,
}

pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    let screen = super::load_screen_as(args.screen.as_deref(), args.screen_name.as_deref())?;
    let Recorded { frames, lost, refused } = record_live(
        &screen,
        &args.ipc.prefix,
        &args.out,
        LiveStop {
            frames: args.frames,
            stream_s: None,
            idle_timeout_s: args.idle_timeout_s,
        },
    )?;
    println!(
        "{}",
        serde_json::json!({"frames": frames, "lost": lost, "refused": refused, "out": args.out.display().to_string()})
    );
    Ok(())
}

/// When a live recording stops (besides the stream's end, a signal, or the idle timeout).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveStop {
    pub frames: Option<u64>,
    /// Stream time after the first frame, s.
    pub stream_s: Option<f64>,
    /// No frame for this long after the first one, s.
    pub idle_timeout_s: f64,
}

/// What a live recording got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    pub frames: u64,
    /// Missing by sequence number.
    pub lost: u64,
    /// Received but invalid (not recorded).
    pub refused: u64,
}

/// Records the running producer's frames into `out`.
pub fn record_live(
    screen: &springwatch_model::ScreenParams,
    prefix: &str,
    out: &std::path::Path,
    stop: LiveStop,
) -> anyhow::Result<Recorded> {
    let idle_timeout = crate::args::duration_option("--idle-timeout-s", stop.idle_timeout_s, 0.0)?;
    let shutdown = crate::proc::shutdown_flag()?;
    let settings = IpcSettings::new(prefix)?;
    let names = ServiceNames::new(&screen.name);
    let node = settings.node(ipc::node_names::RECORD)?;
    let svc = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
    let sub = ipc::subscriber(&svc, "create subscriber")?;
    let mut w = RecordingWriter::create(out, &screen.name).with_context(|| format!("creating {}", out.display()))?;
    let mut expected: Option<u64> = None;
    let mut lost = 0u64;
    let mut refused = 0u64;
    let mut last_frame = Instant::now();
    let mut seen_any = false;
    let mut first_t0: Option<f64> = None;
    eprintln!(
        "recording {} frames of {} (prefix {prefix}) into {}",
        names.frames()?,
        screen.name,
        out.display()
    );
    'outer: loop {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        let mut got = false;
        while let Some(s) = sub.receive().iox("receive")? {
            got = true;
            // A frame the estimator would refuse (another version, a length or rate out of
            // range, non-finite times) is not recorded either: counted and named instead.
            if let Err(error) = s.validate() {
                refused += 1;
                if refused <= 10 {
                    eprintln!("frame seq {} refused, not recorded: {error}", s.seq);
                }
                continue;
            }
            seen_any = true;
            last_frame = Instant::now();
            if let Some(e) = expected
                && s.seq > e
            {
                lost = lost.saturating_add(s.seq - e);
            }
            expected = Some(s.seq + 1);
            w.write_frame(&s)?;
            let t0 = *first_t0.get_or_insert(s.t0_s);
            let end = s.flags & frame_flags::END_OF_STREAM != 0;
            if end
                || stop.frames.is_some_and(|n| w.frames() >= n)
                || stop.stream_s.is_some_and(|d| s.t_end_s() - t0 >= d)
            {
                break 'outer;
            }
        }
        if !got {
            if seen_any && last_frame.elapsed() > idle_timeout {
                eprintln!("no frame for {} s: stopping", stop.idle_timeout_s);
                break;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    let frames = w.finish()?;
    eprintln!("recorded {frames} frames, {lost} lost by sequence number, {refused} refused");
    Ok(Recorded { frames, lost, refused })
}
