//! The sender's pacing: a fixed rate with absolute deadlines (a sleep, then a short spin), with
//! the thread's timer slack at 1 ns while it lasts, after a warm-up that is not recorded.

use std::time::Duration;

use springwatch_wire::clock::monotonic_ns;

use super::transports::RunOptions;

/// The whole sending time including the warm-up, s.
pub fn sending_seconds(opt: &RunOptions) -> f64 {
    opt.seconds + opt.warmup as f64 / opt.rate_hz
}

/// Messages sent after the warm-up.
pub fn measured_count(opt: &RunOptions) -> u64 {
    (opt.seconds * opt.rate_hz).round().max(1.0) as u64
}

/// Restores the thread's timer slack on drop (set to 1 ns while pacing, for precise sleeps).
struct TimerSlack(libc::c_int);

impl TimerSlack {
    fn tight() -> TimerSlack {
        // SAFETY: PR_GET/SET_TIMERSLACK only read/set a per-thread scheduling attribute.
        unsafe {
            let old = libc::prctl(
                libc::PR_GET_TIMERSLACK,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            );
            libc::prctl(
                libc::PR_SET_TIMERSLACK,
                1 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
                0 as libc::c_ulong,
            );
            TimerSlack(old)
        }
    }
}

impl Drop for TimerSlack {
    fn drop(&mut self) {
        if self.0 > 0 {
            // SAFETY: as in `tight`.
            unsafe {
                libc::prctl(
                    libc::PR_SET_TIMERSLACK,
                    self.0 as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                    0 as libc::c_ulong,
                );
            }
        }
    }
}

/// Sleeps until shortly before `deadline_ns`, then spins.
fn wait_until(deadline_ns: u64) {
    const SPIN_NS: u64 = 50_000;
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return;
        }
        let left = deadline_ns - now;
        if left > SPIN_NS + 20_000 {
            std::thread::sleep(Duration::from_nanos(left - SPIN_NS));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Sends warm-up + measured messages at absolute deadlines; returns how many were sent.
pub fn paced(opt: &RunOptions, mut send_one: impl FnMut(u64) -> anyhow::Result<()>) -> anyhow::Result<u64> {
    let _slack = TimerSlack::tight();
    let total = opt.warmup + measured_count(opt);
    let period = 1e9 / opt.rate_hz;
    let start = monotonic_ns() + 1_000_000;
    for seq in 0..total {
        wait_until(start + (seq as f64 * period) as u64);
        send_one(seq)?;
    }
    Ok(total)
}
