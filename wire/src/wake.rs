//! How a process waits for its next input (issue "Real-time latency"). Frames, and the
//! estimates made from them, arrive on a known period at real time: a process can sleep until
//! shortly before the next is due, then busy-poll for it, and fall back to the event wait when
//! it is late. [`Pacer`] learns the period from the arrivals and plans each wait; time as data.

use std::time::Duration;

use serde::Deserialize;

/// How a process waits for its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeMode {
    /// Sleep until the sender's event (the kernel's wake-up on every input).
    Event,
    /// Sleep until shortly before the next input is due, busy-poll for it, and wait for the
    /// event if it is late.
    Predictive,
    /// Spin on the subscriber all the time (one core busy).
    BusyPoll,
}

impl WakeMode {
    pub fn as_str(self) -> &'static str {
        match self {
            WakeMode::Event => "event",
            WakeMode::Predictive => "predictive",
            WakeMode::BusyPoll => "busy-poll",
        }
    }

    pub fn parse(s: &str) -> Option<WakeMode> {
        [WakeMode::Event, WakeMode::Predictive, WakeMode::BusyPoll]
            .into_iter()
            .find(|m| m.as_str() == s)
    }
}

/// `[wake]` of the pipeline settings: how the estimator and the alarm process wait.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WakeSettings {
    pub mode: WakeMode,
    /// Predictive: wake this long before the next input is due, µs (covers the sender's own
    /// jitter and the sleep's overshoot).
    pub lead_us: f64,
    /// Predictive: busy-poll at most this long after the input was due, µs; later, the event
    /// wait takes over.
    pub spin_max_us: f64,
    /// Predictive: as the busy-poll begins, let the process warm its code up on its last input
    /// (the estimator: a shadow step, docs/latency.md "Processing at real time"). A 25 ms wait
    /// leaves the caches cold and the next input's processing about twice as long.
    pub warm_up: bool,
}

impl Default for WakeSettings {
    fn default() -> WakeSettings {
        WakeSettings {
            mode: WakeMode::Predictive,
            lead_us: 300.0,
            spin_max_us: 500.0,
            warm_up: true,
        }
    }
}

/// What to do before looking for input again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WakePlan {
    /// Sleep in the event wait (an input's event still ends it early) for this long.
    Sleep(Duration),
    /// Busy-poll until this time (ns on the caller's clock), or until an input is there.
    Spin { until_ns: u64 },
    /// Wait for the event (the period is not known, or the input is late), at most this long.
    Event(Duration),
}

/// Learns the input period and plans the waits.
#[derive(Debug, Clone)]
pub struct Pacer {
    lead_ns: u64,
    spin_max_ns: u64,
    event_timeout: Duration,
    last_arrival_ns: Option<u64>,
    period_ns: Option<f64>,
    /// Intervals in a row that did not fit the period: after [`RELEARN_AFTER`], the period is
    /// learnt anew.
    misfits: u32,
}

/// Intervals that do not fit the period, in a row, before it is learnt anew.
const RELEARN_AFTER: u32 = 8;

impl Pacer {
    /// `event_timeout`: the longest event wait (the caller's heartbeat needs the loop).
    pub fn new(settings: &WakeSettings, event_timeout: Duration) -> Pacer {
        Pacer {
            lead_ns: (settings.lead_us * 1e3) as u64,
            spin_max_ns: (settings.spin_max_us * 1e3) as u64,
            event_timeout,
            last_arrival_ns: None,
            period_ns: None,
            misfits: 0,
        }
    }

    /// The learnt input period, if any.
    pub fn period(&self) -> Option<Duration> {
        self.period_ns.map(|p| Duration::from_nanos(p as u64))
    }

    /// An input sent at `sent_ns` (its publish time, CLOCK_MONOTONIC of this machine: the
    /// sender's schedule, without our own wake-up latency in it) arrived at `now_ns`. A send
    /// time that is not plausible (after now, or a second before) is replaced by now. Several
    /// inputs at once (a backlog) count as one: only the first of a burst says when they come.
    pub fn on_arrival(&mut self, sent_ns: u64, now_ns: u64) {
        let at = if sent_ns <= now_ns && now_ns - sent_ns < 1_000_000_000 {
            sent_ns
        } else {
            now_ns
        };
        let Some(last) = self.last_arrival_ns.replace(at) else {
            return;
        };
        let interval = at.saturating_sub(last) as f64;
        // Below 50 µs it is the same burst (its first input stays the arrival); above 10 s not
        // a period.
        if interval < 50e3 {
            self.last_arrival_ns = Some(last);
            return;
        }
        if interval > 10e9 {
            return;
        }
        match self.period_ns {
            None => self.period_ns = Some(interval),
            Some(p) if (0.5 * p..=1.5 * p).contains(&interval) => {
                self.period_ns = Some(p + (interval - p) / 8.0);
                self.misfits = 0;
            }
            Some(_) => {
                self.misfits += 1;
                if self.misfits >= RELEARN_AFTER {
                    self.period_ns = Some(interval);
                    self.misfits = 0;
                }
            }
        }
    }

    /// The wait before the next look, at `now_ns`.
    pub fn plan(&self, now_ns: u64) -> WakePlan {
        let (Some(last), Some(period)) = (self.last_arrival_ns, self.period_ns) else {
            return WakePlan::Event(self.event_timeout);
        };
        let due = last + period as u64;
        if now_ns + self.lead_ns < due {
            let sleep = Duration::from_nanos(due - self.lead_ns - now_ns);
            return WakePlan::Sleep(sleep.min(self.event_timeout));
        }
        if now_ns < due + self.spin_max_ns {
            return WakePlan::Spin {
                until_ns: due + self.spin_max_ns,
            };
        }
        WakePlan::Event(self.event_timeout)
    }
}

/// The event wait's timeout may end up to this late (epoll counts whole milliseconds).
const EVENT_WAIT_GRAIN: Duration = Duration::from_millis(2);

/// Waits as `mode` says, for at most `event_timeout` in an event wait; true if it busy-polled
/// (an input there now was caught spinning). `event_wait(d)`: the caller's WaitSet wait (an
/// input's event ends it early); `has_input()`: whether the subscriber holds an input;
/// `warm_up()`: called as a predictive busy-poll begins (the caller does its work once per input).
pub fn wait_for_input(
    mode: WakeMode,
    pacer: &Pacer,
    event_timeout: Duration,
    mut event_wait: impl FnMut(Duration),
    mut has_input: impl FnMut() -> bool,
    mut warm_up: impl FnMut(),
    counts: &mut WakeCounts,
) -> bool {
    match mode {
        WakeMode::Event => {
            event_wait(event_timeout);
            false
        }
        WakeMode::BusyPoll => {
            std::hint::spin_loop();
            true
        }
        WakeMode::Predictive => match pacer.plan(crate::clock::monotonic_ns()) {
            // The event wait's timeout counts in whole milliseconds (epoll): it sleeps all but
            // the last 2 ms, an early input's event still ending it; the rest is a precise
            // sleep (1 µs timer slack), after which the busy-poll begins on time.
            WakePlan::Sleep(d) if d > EVENT_WAIT_GRAIN + Duration::from_millis(1) => {
                event_wait(d - EVENT_WAIT_GRAIN);
                false
            }
            WakePlan::Sleep(d) => {
                std::thread::sleep(d);
                false
            }
            WakePlan::Event(d) => {
                event_wait(d);
                false
            }
            WakePlan::Spin { until_ns } => {
                warm_up();
                while !has_input() {
                    if crate::clock::monotonic_ns() >= until_ns {
                        counts.spins_missed += 1;
                        return false;
                    }
                    // Yield, not a bare spin: the sender itself may be waiting for this core
                    // (on 2 cores the estimator and the alarm spinning at once held the
                    // producer off until their spins ran out, every other frame, measured).
                    std::thread::yield_now();
                }
                true
            }
        },
    }
}

/// How the inputs were met, for the latency report.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WakeCounts {
    /// Inputs found while busy-polling (predictive, or busy-poll).
    pub caught_spinning: u64,
    /// Inputs found after an event wait or a sleep (late, or the period not yet known).
    pub caught_waking: u64,
    /// Spins that ended without an input (it came later than `spin_max_us`).
    pub spins_missed: u64,
}

impl WakeCounts {
    /// A look after a wait found its first input; `spun`: the wait was a busy-poll.
    pub fn met(&mut self, spun: bool) {
        if spun {
            self.caught_spinning += 1;
        } else {
            self.caught_waking += 1;
        }
    }
}

/// Asks the kernel for a 1 µs timer slack for this thread (the default, 50 µs, makes a
/// predictive sleep overshoot by that much). Returns whether it was granted.
pub fn tighten_timer_slack() -> bool {
    // SAFETY: prctl(PR_SET_TIMERSLACK) takes an integer and touches no memory of ours.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong, 0, 0, 0) == 0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn pacer() -> Pacer {
        Pacer::new(&WakeSettings::default(), Duration::from_millis(50))
    }

    #[test]
    fn the_period_is_learnt_and_the_wake_comes_before_the_input() {
        let mut p = pacer();
        assert_eq!(
            p.plan(0),
            WakePlan::Event(Duration::from_millis(50)),
            "nothing known yet"
        );
        // 25 ms frames with ±40 µs jitter.
        let mut t = 1_000 * MS;
        for i in 0..50u64 {
            let jitter = [0, 40_000, 10_000, 30_000][i as usize % 4];
            p.on_arrival(t + jitter, t + jitter);
            t += 25 * MS;
        }
        let period = p.period().expect("learnt").as_nanos() as f64;
        assert!((period - 25e6).abs() < 50e3, "period {period} ns");
        let last = t - 25 * MS + [0, 40_000, 10_000, 30_000][49 % 4];
        // Right after an arrival: sleep until 300 µs before the next is due.
        match p.plan(last + 100_000) {
            WakePlan::Sleep(d) => {
                let wake = last + 100_000 + d.as_nanos() as u64;
                let due = last + period as u64;
                assert!(
                    wake < due && due - wake <= 300_000 + 1,
                    "wake {} µs before due",
                    (due - wake) / 1000
                );
            }
            other => panic!("{other:?}"),
        }
        // Inside the lead: spin, until 500 µs after due.
        let due = last + period as u64;
        assert_eq!(
            p.plan(due - 100_000),
            WakePlan::Spin {
                until_ns: due + 500_000
            }
        );
        // Late: the event.
        assert_eq!(p.plan(due + 600_000), WakePlan::Event(Duration::from_millis(50)));
    }

    #[test]
    fn a_new_rate_is_learnt_anew_and_bursts_do_not_count() {
        let mut p = pacer();
        let mut t = 0;
        for _ in 0..20 {
            t += 25 * MS;
            p.on_arrival(t, t);
            // A backlog right behind it: the same arrival.
            p.on_arrival(t + 10_000, t + 10_000);
        }
        assert!((p.period().expect("learnt").as_nanos() as f64 - 25e6).abs() < 1e4);
        // The sender slows to 100 ms (e.g. a recording replayed slower).
        for _ in 0..(RELEARN_AFTER + 10) {
            t += 100 * MS;
            p.on_arrival(t, t);
        }
        assert!((p.period().expect("learnt").as_nanos() as f64 - 100e6).abs() < 1e5);
        // A long sleep is cut to the event timeout (the heartbeat still runs).
        let mut slow = pacer();
        slow.on_arrival(0, 0);
        slow.on_arrival(5_000 * MS, 5_000 * MS);
        assert_eq!(slow.plan(5_000 * MS), WakePlan::Sleep(Duration::from_millis(50)));
    }

    /// The schedule is the sender's: our own wake-up latency on each arrival does not push the
    /// next wake later (it did, when the receive time was the arrival: the sleep then ended
    /// after the input had come, every time).
    #[test]
    fn the_send_times_set_the_schedule() {
        let mut p = pacer();
        let mut sent = 1_000 * MS;
        for i in 0..20u64 {
            // Received 150–250 µs after the send.
            p.on_arrival(sent, sent + 150_000 + 5_000 * (i % 20));
            sent += 25 * MS;
        }
        let last_sent = sent - 25 * MS;
        // The next is sent at last_sent + 25 ms: the spin begins 300 µs before it.
        assert_eq!(
            p.plan(last_sent + 25 * MS - 200_000),
            WakePlan::Spin {
                until_ns: last_sent + 25 * MS + 500_000
            }
        );
        // A send time from another clock (in the future) is not believed.
        let mut q = pacer();
        q.on_arrival(u64::MAX, 10 * MS);
        q.on_arrival(u64::MAX, 35 * MS);
        assert_eq!(q.period(), Some(Duration::from_millis(25)));
    }

    #[test]
    fn modes_have_names() {
        for m in [WakeMode::Event, WakeMode::Predictive, WakeMode::BusyPoll] {
            assert_eq!(WakeMode::parse(m.as_str()), Some(m));
        }
        assert_eq!(WakeMode::parse("spin"), None);
    }
}
