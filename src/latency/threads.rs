//! Two threads of one process over a crossbeam bounded channel of preallocated buffers
//! (pointer passing, the in-process floor); the receiver spins on `try_recv`.

use std::time::{Duration, Instant};

use anyhow::{Context, anyhow, bail};
use crossbeam::channel::{self, TryRecvError, TrySendError};
use springwatch_wire::clock::monotonic_ns;

use super::pacing::paced;
use super::protocol::{END_MARK, Recorder, read_header, write_message};
use super::transports::{RunOptions, TransportKind, TransportRun};

/// Measures one message size between two threads.
pub fn measure_crossbeam(payload: usize, opt: &RunOptions) -> anyhow::Result<TransportRun> {
    const CAPACITY: usize = 64;
    const POOL: usize = CAPACITY + 8;
    let (tx, rx) = channel::bounded::<Box<[u8]>>(CAPACITY);
    let (back_tx, back_rx) = channel::bounded::<Box<[u8]>>(POOL);
    let mut spare: Vec<Box<[u8]>> = (0..POOL).map(|_| vec![0u8; payload].into_boxed_slice()).collect();
    let mut rec = Recorder::new(opt.warmup)?;
    let receiver = std::thread::Builder::new()
        .name("lat-crossbeam-rx".into())
        .spawn(move || {
            loop {
                match rx.try_recv() {
                    Ok(buf) => {
                        let now = monotonic_ns();
                        let (seq, send_ns) = read_header(&buf);
                        let _ = back_tx.try_send(buf);
                        if rec.on_message(seq, send_ns, now) {
                            break;
                        }
                    }
                    Err(TryRecvError::Empty) => std::hint::spin_loop(),
                    Err(TryRecvError::Disconnected) => break,
                }
            }
            rec
        })
        .context("spawning the crossbeam receiver thread")?;
    let mut send = |seq: u64, send_ns_at: &dyn Fn() -> u64| -> anyhow::Result<()> {
        let mut buf = match spare.pop() {
            Some(b) => b,
            None => back_rx
                .recv_timeout(Duration::from_secs(5))
                .map_err(|_| anyhow!("crossbeam: no free buffer within 5 s (receiver stuck?)"))?,
        };
        write_message(&mut buf, seq, send_ns_at);
        match tx.try_send(buf) {
            Ok(()) => {}
            // Dropped (the receiver sees the gap).
            Err(TrySendError::Full(b)) => spare.push(b),
            Err(TrySendError::Disconnected(_)) => bail!("crossbeam: the receiver thread is gone"),
        }
        while let Ok(b) = back_rx.try_recv() {
            spare.push(b);
        }
        Ok(())
    };
    let outcome = paced(opt, |seq| send(seq, &monotonic_ns)).and_then(|sent| {
        // The terminator: must not be dropped.
        let t0 = Instant::now();
        while tx.is_full() && t0.elapsed() < Duration::from_secs(1) {
            std::thread::yield_now();
        }
        send(sent, &|| END_MARK)?;
        Ok(sent)
    });
    drop(tx);
    let rec = receiver
        .join()
        .map_err(|_| anyhow!("crossbeam: the receiver thread panicked"))?;
    let sent = outcome?;
    let measured = sent.saturating_sub(opt.warmup);
    Ok(TransportRun {
        kind: TransportKind::Crossbeam,
        payload_bytes: payload,
        count: rec.count,
        lost: rec.lost.max(measured.saturating_sub(rec.count)),
        hist: rec.hist,
    })
}
