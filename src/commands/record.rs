//! `springwatch record`: taps the frame service into a CSV recording (replayable, and readable
//! by any tool).

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context;
use springwatch_producer::recording::RecordingWriter;
use springwatch_wire::SensorFrame;
use springwatch_wire::frame::frame_flags;
use springwatch_wire::ipc::{self, DEFAULT_PREFIX, IpcSettings, ServiceNames};

#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// Output file (CSV, one row per sample; configs/README.md "Recordings").
    #[arg(long)]
    pub out: PathBuf,
    /// Screen file (its name selects the services); the paper's SLK3661W if omitted.
    #[arg(long)]
    pub screen: Option<PathBuf>,
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Stop after this many frames.
    #[arg(long)]
    pub frames: Option<u64>,
    /// Stop when no frame arrives for this long after the first one, s.
    #[arg(long, default_value_t = 10.0)]
    pub idle_timeout_s: f64,
}

pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    let screen = super::load_screen(args.screen.as_deref())?;
    let shutdown = crate::proc::shutdown_flag()?;
    let settings = IpcSettings::new(&args.prefix)?;
    let names = ServiceNames::new(&screen.name);
    let node = settings.node("springwatch-record")?;
    let svc = ipc::pubsub::<SensorFrame>(&node, &names.frames()?)?;
    let sub = svc
        .subscriber_builder()
        .buffer_size(ipc::SUBSCRIBER_BUFFER)
        .create()
        .map_err(|e| ipc::IpcError::iox("create subscriber", e))?;
    let mut w =
        RecordingWriter::create(&args.out, &screen.name).with_context(|| format!("creating {}", args.out.display()))?;
    let mut expected: Option<u64> = None;
    let mut lost = 0u64;
    let mut last_frame = Instant::now();
    let mut seen_any = false;
    eprintln!(
        "recording {} frames of {} (prefix {}) into {}",
        names.frames()?,
        screen.name,
        args.prefix,
        args.out.display()
    );
    'outer: loop {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        let mut got = false;
        while let Some(s) = sub.receive().map_err(|e| ipc::IpcError::iox("receive", e))? {
            got = true;
            seen_any = true;
            last_frame = Instant::now();
            if let Some(e) = expected
                && s.seq > e
            {
                lost += s.seq - e;
            }
            expected = Some(s.seq + 1);
            w.write_frame(&s)?;
            let end = s.flags & frame_flags::END_OF_STREAM != 0;
            if end || args.frames.is_some_and(|n| w.frames() >= n) {
                break 'outer;
            }
        }
        if !got {
            if seen_any && last_frame.elapsed() > Duration::from_secs_f64(args.idle_timeout_s.max(0.0)) {
                eprintln!("no frame for {} s: stopping", args.idle_timeout_s);
                break;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    let frames = w.finish()?;
    eprintln!("recorded {frames} frames, {lost} lost by sequence number");
    println!(
        "{}",
        serde_json::json!({"frames": frames, "lost": lost, "out": args.out.display().to_string()})
    );
    Ok(())
}
