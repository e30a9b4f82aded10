//! The operating phase from the tachometer: stopped, run-up, steady, coast-down. The alarm
//! suppresses spring verdicts by design outside steady operation, and an estimate is published
//! at the end of every run-up and coast-down.

use springwatch_wire::estimate::OperatingPhase;

/// Frame-mean speeds over about half a second give the slope.
const HISTORY: usize = 32;

#[derive(Debug, Clone)]
pub struct PhaseDetector {
    rated_rad_s: f64,
    history: [(f64, f64); HISTORY],
    len: usize,
    next: usize,
    phase: OperatingPhase,
    candidate: OperatingPhase,
    candidate_frames: u32,
}

impl PhaseDetector {
    pub fn new(rated_rad_s: f64) -> PhaseDetector {
        PhaseDetector {
            rated_rad_s,
            history: [(0.0, 0.0); HISTORY],
            len: 0,
            next: 0,
            phase: OperatingPhase::Unknown,
            candidate: OperatingPhase::Unknown,
            candidate_frames: 0,
        }
    }

    pub fn phase(&self) -> OperatingPhase {
        self.phase
    }

    pub fn reset(&mut self) {
        *self = PhaseDetector::new(self.rated_rad_s);
    }

    /// Feeds one frame's mean speed at its mid time. Returns the previous phase when the phase
    /// changed.
    pub fn update(&mut self, t_s: f64, mean_speed_rad_s: f64) -> Option<OperatingPhase> {
        self.history[self.next] = (t_s, mean_speed_rad_s);
        self.next = (self.next + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
        let oldest = self.history[(self.next + HISTORY - self.len) % HISTORY];
        let span = t_s - oldest.0;
        let slope = if span > 0.05 {
            (mean_speed_rad_s - oldest.1) / span
        } else {
            0.0
        };
        let w = self.rated_rad_s;
        let ramp = 0.02 * w; // rad/s per s: a ramp of 50 s or faster from 0 to rated
        let raw = if mean_speed_rad_s < 0.05 * w && slope.abs() < ramp {
            OperatingPhase::Stopped
        } else if slope > ramp {
            OperatingPhase::RunUp
        } else if slope < -ramp {
            OperatingPhase::CoastDown
        } else if (mean_speed_rad_s - w).abs() < 0.03 * w {
            OperatingPhase::Steady
        } else {
            OperatingPhase::Unknown
        };
        // Three frames of agreement before a change (a noisy tach must not flap).
        if raw == self.candidate {
            self.candidate_frames += 1;
        } else {
            self.candidate = raw;
            self.candidate_frames = 1;
        }
        if self.candidate != self.phase && self.candidate_frames >= 3 {
            let old = self.phase;
            self.phase = self.candidate;
            return Some(old);
        }
        None
    }
}
