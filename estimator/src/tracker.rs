//! Segments of constant parameters, and the change detector that starts a new one
//! (estimator/README.md "Tracking changes").
//!
//! Every block of data (0.5 s) contributes instrumental-variable normal equations A_b θ = c_b and
//! the model covariance of its score M_b. A segment sums the blocks since the last change; its
//! estimate is θ = (ΣA + P)⁻¹ (Σc + P θ_p) with P, θ_p the information carried in from before.
//!
//! A new block waits `confirm` blocks before it joins the segment. Meanwhile the detector
//! compares the most recent 1, 2, 4, … blocks against everything older (a Wald test of the
//! difference). When it fires, it works out which parameters changed (greedy: the fewest whose
//! change explains the difference) and starts a new segment after the change: the changed
//! parameters start afresh from the weak prior, the others keep what the old segment knew. A load
//! change therefore does not erase the spring estimates, and a break of k1y does not erase m.

use crate::layout::PMAX;
use crate::linalg::{
    Mat, Vecp, chi2_quantile, inverse, mul_vec, pad_identity, sandwich, spd_inverse, spd_inverse_near,
};

/// Normal equations of one block.
#[derive(Debug, Clone, Copy)]
pub struct BlockStats {
    pub t0_s: f64,
    pub t1_s: f64,
    /// False for blocks without usable data (gap settling, no excitation, too few channels).
    pub valid: bool,
    /// In steady operation (the harmonic alone), not a run-up or coast-down.
    pub steady: bool,
    pub a: Mat,
    pub c: Vecp,
    pub m: Mat,
}

impl BlockStats {
    pub fn empty(t0_s: f64) -> BlockStats {
        BlockStats {
            t0_s,
            t1_s: t0_s,
            valid: false,
            steady: false,
            a: Mat::zeros(),
            c: Vecp::zeros(),
            m: Mat::zeros(),
        }
    }
}

/// Normal equations summed over blocks: all of them, and the steady blocks' part (the one a
/// calibration error away from the reference state biases: `Tracker::set_steady_systematic`).
#[derive(Debug, Clone, Copy)]
struct Sums {
    a: Mat,
    c: Vecp,
    m: Mat,
    a_steady: Mat,
    c_steady: Vecp,
    m_steady: Mat,
}

impl Sums {
    fn zero() -> Sums {
        Sums {
            a: Mat::zeros(),
            c: Vecp::zeros(),
            m: Mat::zeros(),
            a_steady: Mat::zeros(),
            c_steady: Vecp::zeros(),
            m_steady: Mat::zeros(),
        }
    }

    fn add(&mut self, b: &BlockStats) {
        self.a += b.a;
        self.c += b.c;
        self.m += b.m;
        if b.steady {
            self.a_steady += b.a;
            self.c_steady += b.c;
            self.m_steady += b.m;
        }
    }

    fn plus(&self, o: &Sums) -> Sums {
        Sums {
            a: self.a + o.a,
            c: self.c + o.c,
            m: self.m + o.m,
            a_steady: self.a_steady + o.a_steady,
            c_steady: self.c_steady + o.c_steady,
            m_steady: self.m_steady + o.m_steady,
        }
    }

    fn minus(&self, o: &Sums) -> Sums {
        Sums {
            a: self.a - o.a,
            c: self.c - o.c,
            m: self.m - o.m,
            a_steady: self.a_steady - o.a_steady,
            c_steady: self.c_steady - o.c_steady,
            m_steady: self.m_steady - o.m_steady,
        }
    }
}

/// Blocks kept for the detector: the longest test window plus the confirmation wait.
const RING: usize = 160;
/// Longest test window, blocks.
const MAX_TEST_BLOCKS: usize = 128;

#[derive(Debug, Clone)]
struct Segment {
    /// First block whose data this segment uses.
    start_block: u64,
    /// Blocks [start_block, merged_end) are in the sums.
    merged_end: u64,
    sums: Sums,
    prior_theta: Vecp,
    prior_prec: Mat,
    /// Per parameter: the start of the data its value rests on, s.
    param_start_s: [f64; PMAX],
    /// End of the last merged block, s.
    end_s: f64,
    /// Merged blocks with data.
    blocks: u32,
    /// What was known when this segment began (for a change that interrupts it young).
    origin: Option<Checkpoint>,
}

/// The state a segment started from: the mature estimate before a change, and what changed.
#[derive(Debug, Clone, Copy)]
struct Checkpoint {
    theta: Vecp,
    cov: Mat,
    changed: [bool; PMAX],
    param_start_s: [f64; PMAX],
}

/// Model error a loss the attribution missed must stand out of, in σ of the drift's systematic
/// (`Tracker::missed_loss`): the drift counts the calibration's errors at 1σ, and the bias it
/// predicts fell 7× short of the one measured away from the reference (`Tracker::seen_before`).
const MISSED_LOSS_MODEL_SIGMAS: f64 = 3.0;

/// A segment with fewer blocks than this, interrupted by another change, is not trusted: its
/// data are dropped and both changes are worked out together from the state before it (two
/// events a second apart, such as a break and a load step, would otherwise mix).
const MATURE_BLOCKS: u32 = 10;

/// An estimate with its covariance.
#[derive(Debug, Clone, Copy)]
pub struct Posterior {
    pub theta: Vecp,
    pub cov: Mat,
    pub param_start_s: [f64; PMAX],
    pub end_s: f64,
    /// Number of merged blocks with data in the segment.
    pub blocks: u32,
}

/// A detected change.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChangeEvent {
    /// Start of the new segment's data, s.
    pub at_s: f64,
    /// The earliest the change can have taken effect: the start of the first block the old
    /// segment does not keep, s (the change lies between this and `at_s`, the guard's end).
    pub from_s: f64,
    /// Which parameters changed.
    pub changed: [bool; PMAX],
    /// The test statistic and its threshold.
    pub statistic: f64,
    pub threshold: f64,
    pub window_blocks: usize,
    /// The estimate before the change (relative θ; the segment's, or the young segment's
    /// origin): the state the data before it describe.
    pub theta_before: [f64; PMAX],
}

/// Work queued at a block end, done one item per frame to keep every frame's cost bounded.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Work {
    /// Test the `len` most recent blocks ending at block `end` (exclusive).
    Test { end: u64, len: usize },
}

/// The segment tracker. Allocation-free after construction.
#[derive(Debug, Clone)]
pub struct Tracker {
    n: usize,
    confirm_blocks: u64,
    max_window_blocks: u64,
    prior_var: f64,
    ring: Vec<BlockStats>,
    head: u64,
    seg: Segment,
    queue: [Option<Work>; 16],
    threshold: f64,
    threshold_attribution: f64,
    changes: u64,
    /// A change detected at this block; its attribution waits for clean data after it.
    pending_change: Option<PendingChange>,
    last_event: Option<ChangeEvent>,
    /// Parameters that are spring stiffnesses (the rest, e.g. the mass, change either way).
    stiffness_param: [bool; PMAX],
    /// V⁻¹ of the latest test over the longest window (`MAX_TEST_BLOCKS`): what the detector
    /// can see of a change now (`Tracker::detectable_change`). None before the first.
    longest_test_vinv: Option<Mat>,
    /// Detections that did not persist (an impulsive disturbance, such as a large lump landing
    /// on the deck), whose blocks were set aside.
    transients: u64,
    /// Covariance of what model error alone makes new data differ from the segment's estimate
    /// (`Tracker::set_systematic`); zero by default.
    systematic: Mat,
    /// Covariance of the bias a calibration error gives a free fit of steady data here, less
    /// the segment prior's (`Tracker::set_steady_systematic`); zero by default.
    steady_systematic: Mat,
    /// Segments begun after the first (a change, or a fold of the window into the prior).
    segments: u64,
}

#[derive(Debug, Clone, Copy)]
struct PendingChange {
    /// First block after the data the old segment keeps.
    old_split: u64,
    /// First block of the change (moves on if a second change follows within the wait).
    split: u64,
    statistic: f64,
    window_blocks: usize,
    /// The change the test saw (recent window against the segment), relative.
    delta: Vecp,
}

/// Blocks after a detected change that are not used: the change itself and the filters' memory
/// of the old state (a load or stiffness step is smeared over ≈ 0.3 s by the high-pass).
const GUARD_BLOCKS: u64 = 2;
/// Clean blocks after the guard on which the changed parameters are worked out.
const ATTRIBUTION_BLOCKS: u64 = 2;

impl Tracker {
    /// `n` parameters, all with nominal value 1 and prior σ `prior_sigma_rel`.
    pub fn new(n: usize, prior_sigma_rel: f64, confirm_blocks: u64, max_window_blocks: u64, p_value: f64) -> Tracker {
        let prior_var = prior_sigma_rel * prior_sigma_rel;
        let mut prior_prec = Mat::zeros();
        for i in 0..n {
            prior_prec[(i, i)] = 1.0 / prior_var;
        }
        let mut prior_theta = Vecp::zeros();
        for i in 0..n {
            prior_theta[i] = 1.0;
        }
        Tracker {
            n,
            confirm_blocks,
            max_window_blocks: max_window_blocks.max(2 * RING as u64),
            prior_var,
            ring: vec![BlockStats::empty(0.0); RING],
            head: 0,
            seg: Segment {
                start_block: 0,
                merged_end: 0,
                sums: Sums::zero(),
                prior_theta,
                prior_prec,
                param_start_s: [0.0; PMAX],
                end_s: 0.0,
                blocks: 0,
                origin: None,
            },
            queue: [None; 16],
            threshold: chi2_quantile(n, p_value),
            // The changed set explains the difference when the rest would not itself count as a
            // change: a parameter left out by mistake is caught by the next test, one reset by
            // mistake loses what was known about it.
            threshold_attribution: p_value,
            changes: 0,
            pending_change: None,
            last_event: None,
            stiffness_param: [false; PMAX],
            longest_test_vinv: None,
            transients: 0,
            systematic: Mat::zeros(),
            steady_systematic: Mat::zeros(),
            segments: 0,
        }
    }

    /// What model error alone makes a fit of new data differ from the segment's estimate, as a
    /// covariance (relative θ): commissioned, the calibration's drift away from the reference
    /// state (crate::drift). The change test, the persistence check and the attribution count
    /// it with the data's noise, so that a difference model error explains is no change: a
    /// better estimate is not replaced by a steady-state attribution the data determine less
    /// well (issue 13).
    pub fn set_systematic(&mut self, s: Mat) {
        self.systematic = s;
    }

    /// Covariance of the difference of two independent estimates, with the systematic part.
    fn difference_cov(&self, cov_a: &Mat, cov_b: &Mat) -> Mat {
        cov_a + cov_b + self.systematic
    }

    /// The smallest change of Σ wᵢθᵢ (relative) that the detector's longest window would find,
    /// were it all in that sum (the least-norm change Δθ = w·Δ/|w|²: statistic
    /// Δ²·wᵀV⁻¹w/|w|⁴ against the threshold). `None` until that window has been tested once.
    /// A parameter the steady data cannot see change is not one the monitor can vouch for now,
    /// however well it was known before (issue 13: never a confident wrong number).
    pub fn detectable_change(&self, params: &[(usize, f64)]) -> Option<f64> {
        let vinv = self.longest_test_vinv.as_ref()?;
        let w2: f64 = params.iter().map(|&(_, w)| w * w).sum();
        let mut q = 0.0;
        for &(i, wi) in params {
            for &(j, wj) in params {
                q += wi * wj * vinv[(i, j)];
            }
        }
        Some(if q > 0.0 {
            w2 * (self.threshold / q).sqrt()
        } else {
            f64::INFINITY
        })
    }

    /// Marks which parameters are stiffnesses (attribution prefers losses for them).
    pub fn set_stiffness_params(&mut self, mask: [bool; PMAX]) {
        self.stiffness_param = mask;
    }

    pub fn changes(&self) -> u64 {
        self.changes
    }

    /// Detections set aside because the data after them showed no change (`Tracker::transient`).
    pub fn transients(&self) -> u64 {
        self.transients
    }

    fn block(&self, i: u64) -> &BlockStats {
        &self.ring[(i % RING as u64) as usize]
    }

    /// Adds the next block; merges blocks that have waited long enough; queues tests.
    pub fn push_block(&mut self, b: BlockStats) {
        let slot = (self.head % RING as u64) as usize;
        self.ring[slot] = b;
        self.head += 1;
        if b.valid {
            let mut len = 1usize;
            let mut q = 0;
            let span = (self.head - self.seg.start_block) as usize;
            while len <= MAX_TEST_BLOCKS && len < span.max(2) && q < self.queue.len() {
                // Long windows look for slow or weak changes: testing them every L/4 blocks
                // is soon enough and keeps the per-block work small.
                if !self.head.is_multiple_of((len as u64 / 4).max(1)) {
                    len *= 2;
                    continue;
                }
                if self.queue[q].is_none() {
                    self.queue[q] = Some(Work::Test { end: self.head, len });
                    len *= 2;
                }
                q += 1;
            }
        }
        if let Some(mut pc) = self.pending_change {
            if self.head >= pc.split + GUARD_BLOCKS + ATTRIBUTION_BLOCKS {
                if self.blocks_consistent(self.head - 2, self.head - 1) {
                    self.pending_change = None;
                    if self.transient(&pc) {
                        self.set_aside(&pc);
                        // Merging resumes below, without the disturbance.
                    } else {
                        self.attribute_and_restart(pc);
                        return;
                    }
                } else {
                    // Another change inside the wait (a break and a load step a second apart):
                    // the new data must start after it; both are attributed together.
                    pc.split = self.head - 1;
                    self.pending_change = Some(pc);
                    return;
                }
            } else {
                return;
            }
        }
        // A segment that has no data yet takes blocks at once rather than show its prior.
        let wait = if self.seg.blocks < 2 { 0 } else { self.confirm_blocks };
        while self.head - self.seg.merged_end > wait {
            self.merge_next();
        }
        if self.seg.merged_end - self.seg.start_block > self.max_window_blocks {
            self.fold();
        }
    }

    fn merge_next(&mut self) {
        let i = self.seg.merged_end;
        let b = *self.block(i);
        if b.valid {
            self.seg.sums.add(&b);
            self.seg.blocks += 1;
        }
        self.seg.end_s = b.t1_s.max(self.seg.end_s);
        self.seg.merged_end += 1;
    }

    /// The window grew past its limit: what the segment knows becomes the prior of a new one,
    /// with its uncertainty doubled so that old data fade.
    fn fold(&mut self) {
        let p = self.posterior();
        let mut cov = p.cov * 4.0;
        pad_identity(&mut cov, self.n);
        if let Some(prec) = spd_inverse(&cov, self.n) {
            self.seg.prior_prec = prec;
            self.seg.prior_theta = p.theta;
        }
        self.seg.sums = Sums::zero();
        self.seg.start_block = self.seg.merged_end;
        self.seg.blocks = 0;
        // The new segment begins from what the old one knew, not at a change: a change soon
        // after is worked out from this prior, not from the state before the last change.
        self.seg.origin = None;
        self.segments += 1;
    }

    /// Segments begun since the first: a change, or the window folded into the prior. What a
    /// segment's data carry then becomes its successor's prior (crate::drift follows it).
    pub fn segments(&self) -> u64 {
        self.segments
    }

    /// Sums of blocks [from, to) that are in the ring and valid.
    fn sum_blocks(&self, from: u64, to: u64) -> Sums {
        let mut sums = Sums::zero();
        for i in from..to {
            let b = self.block(i);
            if b.valid {
                sums.add(b);
            }
        }
        sums
    }

    fn solve(&self, a: &Mat, c: &Vecp, m: &Mat, prior_prec: &Mat, prior_theta: &Vecp) -> Option<(Vecp, Mat)> {
        let n = self.n;
        let inv = inverse(&(a + prior_prec), n)?;
        let theta = mul_vec(&inv, &(c + mul_vec(prior_prec, prior_theta, n)), n);
        let cov = sandwich(&inv, &(m + prior_prec), n);
        Some((theta, cov))
    }

    fn weak_prior(&self) -> (Mat, Vecp) {
        let mut p = Mat::zeros();
        let mut t = Vecp::zeros();
        for i in 0..self.n {
            p[(i, i)] = 1.0 / self.prior_var;
            t[i] = 1.0;
        }
        (p, t)
    }

    /// The current estimate from the merged blocks.
    pub fn posterior(&self) -> Posterior {
        let s = &self.seg;
        // While a change waits for its attribution, the estimate is what the data before it
        // say: the newest value that can be stood behind.
        if let Some(pc) = self.pending_change
            && let Some(old) = self.old_sums(pc.old_split)
            && let Some((theta, cov)) = self.solve_segment(&old)
        {
            return Posterior {
                theta,
                cov,
                param_start_s: s.param_start_s,
                end_s: self.block(pc.old_split.saturating_sub(1)).t1_s,
                blocks: s.blocks,
            };
        }
        let (theta, cov) = self.solve_segment(&s.sums).unwrap_or_else(|| {
            (
                s.prior_theta,
                spd_inverse(&s.prior_prec, self.n).unwrap_or(Mat::identity()),
            )
        });
        Posterior {
            theta,
            cov,
            param_start_s: s.param_start_s,
            end_s: s.end_s,
            blocks: s.blocks,
        }
    }

    /// How much of the current estimate the segment's own data carry: (G_steady, G) with
    /// G = (ΣA + P)⁻¹ΣA, and G_steady the same of the steady blocks' A alone. A systematic error
    /// that would shift a free fit of steady data by δ (and a transient's little: MODEL.md
    /// "Transients are robust") shifts an estimate from these sums by G_steady·δ; the prior, from
    /// before the segment, holds (I − G) of its own. The sums are taken unweighed: the estimate
    /// weighs its steady data down by their bias (`Tracker::weighed`) and so carries less, and
    /// the drift's σ is kept at what unweighed data would carry on purpose (with the weighed
    /// gain, coverage fell short: estimator/README.md "Away from the reference state").
    pub fn data_gain(&self) -> Option<(Mat, Mat)> {
        let s = &self.seg;
        let inv = inverse(&(s.sums.a + s.prior_prec), self.n)?;
        Some((
            crate::linalg::mul(&inv, &s.sums.a_steady, self.n),
            crate::linalg::mul(&inv, &s.sums.a, self.n),
        ))
    }

    /// Commissioned: the covariance of the bias a calibration error gives a free fit of steady
    /// data at the current state, less the bias the segment's prior carries already
    /// (crate::drift; the shift D less the prior's T, per calibration error at its σ). The
    /// estimate weighs its steady data with it (`Tracker::weighed`), so that steady data away
    /// from the reference cannot move what only their bias would move: on the light-damping
    /// screen the k_iy's twist, which the run-up determined (estimator/README.md "Away from the
    /// reference state").
    pub fn set_steady_systematic(&mut self, s: Mat) {
        self.steady_systematic = s;
    }

    /// The sums as the estimate weighs them: the steady part's bias (S, above) counted in its
    /// weight, a consider-parameter (Schmidt) update. The steady blocks' equations A·θ = c carry
    /// the bias as A·b, b ~ (0, S), beside the score's noise M: their covariance is
    /// V = M + A·S·Aᵀ, and the generalised least-squares equations Aᵀ·V⁻¹·A·θ = Aᵀ·V⁻¹·c weigh
    /// them by it (symmetric and positive semi-definite, as the instrumental variables' A is not).
    /// The score's covariance kept is the noise's, W·M·Wᵀ with W = Aᵀ·V⁻¹: the bias is added to σ
    /// by crate::drift (`Tracker::data_gain`). S = 0 (uncommissioned) leaves the sums as they
    /// are. None if V is singular.
    fn weighed(&self, sums: &Sums) -> Option<Sums> {
        let n = self.n;
        let s = &self.steady_systematic;
        if s.iter().all(|&x| x == 0.0) {
            return Some(*sums);
        }
        let mut v = sums.m_steady + sandwich(&sums.a_steady, s, n);
        let scale = (0..n).map(|i| v[(i, i)]).fold(0.0, f64::max);
        if scale <= 0.0 {
            // No steady data in the sums.
            return Some(*sums);
        }
        // Parameters the steady data do not see have zero rows in A and M: keep V invertible.
        for i in 0..n {
            v[(i, i)] += 1e-12 * scale;
        }
        let w = crate::linalg::mul(&sums.a_steady.transpose(), &spd_inverse(&v, n)?, n);
        let a_steady = crate::linalg::mul(&w, &sums.a_steady, n);
        let c_steady = mul_vec(&w, &sums.c_steady, n);
        let m_steady = sandwich(&w, &sums.m_steady, n);
        Some(Sums {
            a: sums.a - sums.a_steady + a_steady,
            c: sums.c - sums.c_steady + c_steady,
            m: sums.m - sums.m_steady + m_steady,
            a_steady,
            c_steady,
            m_steady,
        })
    }

    /// The segment's estimate from `sums` of its data and its prior, the data weighed.
    fn solve_segment(&self, sums: &Sums) -> Option<(Vecp, Mat)> {
        let w = self.weighed(sums)?;
        let s = &self.seg;
        self.solve(&w.a, &w.c, &w.m, &s.prior_prec, &s.prior_theta)
    }

    /// Drops the blocks that have not joined the segment yet (their data are suspect: a sensor
    /// fault was found that may have begun before it was detected).
    pub fn discard_pending(&mut self) {
        for i in self.seg.merged_end..self.head {
            let slot = (i % RING as u64) as usize;
            self.ring[slot].valid = false;
        }
        self.queue = [None; 16];
        // A change seen in those blocks may have been the fault itself.
        self.pending_change = None;
    }

    /// Does one queued item of work; returns a change if one was attributed since the last call.
    pub fn work(&mut self) -> Option<ChangeEvent> {
        if let Some(q) = self.queue.iter().position(|w| w.is_some())
            && let Some(Work::Test { end, len }) = self.queue[q].take()
            && self.pending_change.is_none()
        {
            self.test(end, len);
        }
        self.take_event()
    }

    fn test(&mut self, end: u64, len: usize) -> Option<()> {
        let split = end.checked_sub(len as u64)?;
        if split < self.seg.start_block || self.head - split > RING as u64 || end > self.head {
            return None;
        }
        // Recent: the len blocks before `end`, against a weak prior only.
        let recent = self.sum_blocks(split, end);
        let (wp, wt) = self.weak_prior();
        let (theta_r, cov_r) = self.solve(&recent.a, &recent.c, &recent.m, &wp, &wt)?;
        // Old: the segment's merged sums plus pending blocks before the split.
        let (theta_o, cov_o) = self.solve_segment(&self.old_sums(split)?)?;
        let delta = theta_r - theta_o;
        let vinv = spd_inverse_near(&self.difference_cov(&cov_r, &cov_o), self.n)?;
        if len == MAX_TEST_BLOCKS {
            // What the data can see change, without the systematic term: that term is the
            // harmonic's alone and overstates model error where the ambient response carries
            // the information (with it, every k_iy of the light-damping screen under a feed was
            // CHANGE_UNSEEN after each load step: 7,412 identifiable k_iy estimates in 2.5 h).
            self.longest_test_vinv = spd_inverse_near(&(cov_r + cov_o), self.n);
        }
        let u = mul_vec(&vinv, &delta, self.n);
        let stat = (0..self.n).map(|i| delta[i] * u[i]).sum::<f64>();
        // NaN never counts as a change.
        if stat.is_nan() || stat <= self.threshold || self.seen_before(split, &theta_r, &cov_r, &delta, &cov_o) {
            return None;
        }
        // Work out what changed once clean data after the change are in (see push_block).
        self.pending_change = Some(PendingChange {
            old_split: split,
            split,
            statistic: stat,
            window_blocks: len,
            delta,
        });
        self.queue = [None; 16];
        None
    }

    /// Whether the segment's own data before `split` differ from the recent window's fit
    /// (θ_r, cov_r) as little as the noise allows, and the difference from the estimate
    /// (`delta`, against cov_o) is no change the attribution missed: then what the test saw is
    /// no change in time, but a difference the segment's data showed all along.
    ///
    /// At light damping a free fit of steady data is biased along the directions the harmonic
    /// barely sees (the k_iy's twist), at a state away from the reference by more than
    /// crate::drift accounts for. The case: the paper's screen at the limit errors, damping
    /// 30 % low, k1y −20 %: there the twist sum of a free fit is 0.17 off, where the drift's σ
    /// is 0.024 and the calibration's actual errors predict 0.004. Tested against the estimate,
    /// which the run-up had sized, that bias freed all four k_iy to steady data 5–30 s after a
    /// right sizing, and they ended 5 points off at 7σ. A transient tells such a bias from a
    /// change; steady data need the change in time (issue 13 item 4: a better estimate is not
    /// replaced by a worse one). A young segment (fewer than `MATURE_BLOCKS`) is tested against
    /// its estimate alone, as before.
    fn seen_before(&self, split: u64, theta_r: &Vecp, cov_r: &Mat, delta: &Vecp, cov_o: &Mat) -> bool {
        if self.seg.blocks < MATURE_BLOCKS {
            return false;
        }
        let Some(old) = self.old_sums(split) else {
            return false;
        };
        let (wp, wt) = self.weak_prior();
        let Some((theta_b, cov_b)) = self.solve(&old.a, &old.c, &old.m, &wp, &wt) else {
            return false;
        };
        let in_time = theta_r - theta_b;
        let Some(vinv) = spd_inverse_near(&(cov_r + cov_b), self.n) else {
            return false;
        };
        quadratic(&in_time, &vinv, self.n) <= self.threshold && !self.missed_loss(delta, &(cov_r + cov_o))
    }

    /// Whether a difference from the estimate (`delta`; `cov` the data's part of its
    /// covariance) is a loss the attribution of the segment's change missed. Two k_iy breaking
    /// at once, the first attribution frees one; the other shows only against the estimate
    /// (`tests/commission_acceptance.rs::two_breaks_at_once_wait_as_size_pending_until_the_data_size_them`).
    /// It must stand out of model error at `MISSED_LOSS_MODEL_SIGMAS`, and its attribution
    /// (`Tracker::attribute`) must lower by more than 3σ a spring the segment holds (one its
    /// change did not free: a freed one rests on the segment's own data, which the test in
    /// time covers) and raise none by as much: springs lose stiffness, and the twist bias
    /// raises two k_iy and lowers two.
    fn missed_loss(&self, delta: &Vecp, cov: &Mat) -> bool {
        let n = self.n;
        let k = MISSED_LOSS_MODEL_SIGMAS * MISSED_LOSS_MODEL_SIGMAS;
        let Some(vinv) = spd_inverse_near(&(cov + self.systematic * k), n) else {
            return true;
        };
        if quadratic(delta, &vinv, n) <= self.threshold {
            return false;
        }
        let set = self.attribute(delta, &vinv);
        let Some((change, change_cov)) = set_change(&mul_vec(&vinv, delta, n), &vinv, &set, n) else {
            return true;
        };
        let freed = self.seg.origin.map_or([false; PMAX], |o| o.changed);
        let moved =
            |i: usize| set[i] && self.stiffness_param[i] && change[i].abs() > 3.0 * change_cov[(i, i)].max(0.0).sqrt();
        let raised = (0..n).any(|i| moved(i) && change[i] > 0.0);
        let held_lowered = (0..n).any(|i| moved(i) && !freed[i] && change[i] < 0.0);
        held_lowered && !raised
    }

    /// The state before a change and the clean blocks after its guard, each solved: (θ_o, cov_o,
    /// θ_r, cov_r). A young segment interrupted is compared from the state it began from.
    fn before_and_after(&self, pc: &PendingChange) -> Option<(Vecp, Mat, Vecp, Mat)> {
        let (theta_o, cov_o) = self.solve_segment(&self.old_sums(pc.old_split)?)?;
        let after = self.sum_blocks(pc.split + GUARD_BLOCKS, self.head);
        let (wp, wt) = self.weak_prior();
        let (theta_r, cov_r) = self.solve(&after.a, &after.c, &after.m, &wp, &wt)?;
        Some(match self.seg.origin.filter(|_| self.seg.blocks < MATURE_BLOCKS) {
            Some(o) => (o.theta, o.cov, theta_r, cov_r),
            None => (theta_o, cov_o, theta_r, cov_r),
        })
    }

    /// Whether a detection did not persist: the clean blocks after its guard show none of the
    /// change the test saw, and would have shown it. An impact of a large lump on the deck is an
    /// impulse of equation error far beyond the blocks' Gaussian noise model (the feed's lump
    /// sizes have a Pareto tail), and fires the short windows without any parameter changing.
    ///
    /// The part of the detected change δ found again after the guard is s = δᵀV⁻¹δ_after / δᵀV⁻¹δ,
    /// with σ_s = 1/√(δᵀV⁻¹δ). A transient: s below 3σ_s, where the data could tell (3σ_s below
    /// half of the change), and nothing else changed (χ² of δ_after within the threshold). A
    /// long window's detection overlaps the blocks after its guard, so it always persists.
    fn transient(&self, pc: &PendingChange) -> bool {
        let n = self.n;
        let Some((theta_o, cov_o, theta_r, cov_r)) = self.before_and_after(pc) else {
            return false;
        };
        let Some(vinv) = spd_inverse_near(&self.difference_cov(&cov_r, &cov_o), n) else {
            return false;
        };
        let after = theta_r - theta_o;
        let u = mul_vec(&vinv, &pc.delta, n);
        let q: f64 = (0..n).map(|i| pc.delta[i] * u[i]).sum();
        if !(q.is_finite() && q > 0.0) {
            return false;
        }
        let sigma_s = 1.0 / q.sqrt();
        let found = (0..n).map(|i| after[i] * u[i]).sum::<f64>() / q;
        let w = mul_vec(&vinv, &after, n);
        let chi2_after: f64 = (0..n).map(|i| after[i] * w[i]).sum();
        3.0 * sigma_s < 0.5 && found < 3.0 * sigma_s && chi2_after <= self.threshold
    }

    /// Sets aside the blocks of a detection that did not persist (those not yet in the
    /// segment), and counts it.
    fn set_aside(&mut self, pc: &PendingChange) {
        let end = (pc.old_split + pc.window_blocks as u64)
            .max(pc.split + GUARD_BLOCKS)
            .min(self.head);
        for i in pc.old_split.max(self.seg.merged_end)..end {
            let slot = (i % RING as u64) as usize;
            self.ring[slot].valid = false;
        }
        self.transients += 1;
    }

    /// Compares the segment before the change with the clean blocks after its guard, finds the
    /// changed parameters, and starts the new segment.
    fn attribute_and_restart(&mut self, pc: PendingChange) {
        let n = self.n;
        let new_start = pc.split + GUARD_BLOCKS;
        let Some((theta_o, cov_o, theta_r, cov_r)) = self.before_and_after(&pc) else {
            return;
        };
        // A young segment interrupted: start again from the state it began from.
        let young = self.seg.origin.filter(|_| self.seg.blocks < MATURE_BLOCKS);
        let delta = theta_r - theta_o;
        // Rounding may leave the difference's covariance just short of definite: freeing every
        // parameter for that reset what a healthy screen's springs were known to (random screen
        // 137, uncommissioned, b = 0.001: all twelve size-pending at 97 s, 10–300 % off).
        let mut changed = match spd_inverse_near(&self.difference_cov(&cov_r, &cov_o), n) {
            Some(vinv) => {
                let set = self.attribute(&delta, &vinv);
                self.significant_only(&delta, &vinv, set)
            }
            None => [true; PMAX],
        };
        if let Some(o) = young {
            for i in 0..n {
                changed[i] |= o.changed[i];
            }
            self.seg.param_start_s = o.param_start_s;
        }
        let at_s = self.block(new_start).t0_s;
        self.restart(new_start, &theta_o, &cov_o, &changed, at_s);
        self.changes += 1;
        self.last_event = Some(ChangeEvent {
            at_s,
            from_s: self.block(pc.old_split).t0_s.min(at_s),
            changed,
            statistic: pc.statistic,
            threshold: self.threshold,
            window_blocks: pc.window_blocks,
            theta_before: std::array::from_fn(|i| if i < n { theta_o[i] } else { 0.0 }),
        });
    }

    /// The attribution's springs whose change stands out of its σ (3σ, model error counted):
    /// the others are held (issue 13 item 4: a better estimate is not replaced by one the data
    /// determine less well unless the evidence for it is significant given σ). The least
    /// significant is dropped first, and the rest re-solved without it.
    fn significant_only(&self, delta: &Vecp, vinv: &Mat, mut set: [bool; PMAX]) -> [bool; PMAX] {
        let n = self.n;
        let u = mul_vec(vinv, delta, n);
        loop {
            let Some((change, cov)) = set_change(&u, vinv, &set, n) else {
                return set;
            };
            let z = |i: usize| change[i].abs() / cov[(i, i)].max(f64::MIN_POSITIVE).sqrt();
            let weakest = (0..n)
                .filter(|&i| set[i] && self.stiffness_param[i])
                .min_by(|&a, &b| z(a).total_cmp(&z(b)));
            match weakest {
                Some(i) if z(i) <= 3.0 && (0..n).filter(|&j| set[j]).count() > 1 => set[i] = false,
                _ => return set,
            }
        }
    }

    /// The change found at the last block end, once.
    pub fn take_event(&mut self) -> Option<ChangeEvent> {
        self.last_event.take()
    }

    /// Whether two blocks (each alone, against the weak prior) agree: no change between them.
    fn blocks_consistent(&self, i: u64, j: u64) -> bool {
        let (wp, wt) = self.weak_prior();
        let bi = self.block(i);
        let bj = self.block(j);
        if !bi.valid || !bj.valid {
            return true;
        }
        let (Some((ti, ci)), Some((tj, cj))) = (
            self.solve(&bi.a, &bi.c, &bi.m, &wp, &wt),
            self.solve(&bj.a, &bj.c, &bj.m, &wp, &wt),
        ) else {
            return true;
        };
        let d = ti - tj;
        match spd_inverse(&(ci + cj), self.n) {
            Some(vinv) => {
                let u = mul_vec(&vinv, &d, self.n);
                (0..self.n).map(|k| d[k] * u[k]).sum::<f64>() <= self.threshold
            }
            None => true,
        }
    }

    /// Sums of the data before block `split` that belong to the segment.
    fn old_sums(&self, split: u64) -> Option<Sums> {
        let s = &self.seg;
        if split >= s.merged_end {
            Some(s.sums.plus(&self.sum_blocks(s.merged_end, split)))
        } else {
            // Part of the merged sums is recent: subtract it (it is still in the ring).
            if self.head - split > RING as u64 {
                return None;
            }
            Some(s.sums.minus(&self.sum_blocks(split, s.merged_end)))
        }
    }

    /// Greedy: the smallest set of parameters whose change explains `delta` (the rest of the
    /// difference has χ² below the attribution threshold).
    fn attribute(&self, delta: &Vecp, vinv: &Mat) -> [bool; PMAX] {
        let n = self.n;
        let mut changed = [false; PMAX];
        let u = mul_vec(vinv, delta, n);
        let total = (0..n).map(|i| delta[i] * u[i]).sum::<f64>();
        let mut k = 0;
        while k < n {
            // Residual χ² if the set S (changed + candidate j) is free:
            // Δᵀ V⁻¹ Δ − u_Sᵀ (V⁻¹_SS)⁻¹ u_S.
            let mut best: Option<(usize, f64)> = None;
            for j in 0..n {
                if changed[j] {
                    continue;
                }
                let mut set = changed;
                set[j] = true;
                let (expl, d) = explained(&u, vinv, &set, n, j);
                // Springs lose stiffness; a spring that seems to gain it is believed only if
                // it explains the difference by a detection threshold's worth better.
                let penalty = if self.stiffness_param[j] && d > 0.0 {
                    self.threshold
                } else {
                    0.0
                };
                let res = total - expl + penalty;
                if best.is_none_or(|(_, r)| res < r) {
                    best = Some((j, res));
                }
            }
            let Some((j, res)) = best else { break };
            changed[j] = true;
            k += 1;
            let dof = n - k;
            if dof == 0 || res < chi2_quantile(dof, self.threshold_attribution) {
                break;
            }
        }
        changed
    }

    fn restart(&mut self, new_start: u64, theta_o: &Vecp, cov_o: &Mat, changed: &[bool; PMAX], at_s: f64) {
        let n = self.n;
        let mut cov = *cov_o;
        let mut theta = *theta_o;
        for i in 0..n {
            if changed[i] {
                for j in 0..n {
                    cov[(i, j)] = 0.0;
                    cov[(j, i)] = 0.0;
                }
                cov[(i, i)] = self.prior_var;
                theta[i] = 1.0;
            }
        }
        let (wp, wt) = self.weak_prior();
        let (prec, theta) = match spd_inverse(&cov, n) {
            Some(p) => (p, theta),
            None => (wp, wt),
        };
        let origin = Checkpoint {
            theta: *theta_o,
            cov: *cov_o,
            changed: *changed,
            param_start_s: self.seg.param_start_s,
        };
        let mut param_start_s = self.seg.param_start_s;
        for i in 0..n {
            if changed[i] {
                param_start_s[i] = at_s;
            }
        }
        self.seg = Segment {
            start_block: new_start,
            merged_end: new_start,
            sums: Sums::zero(),
            prior_theta: theta,
            prior_prec: prec,
            param_start_s,
            end_s: at_s,
            blocks: 0,
            origin: Some(origin),
        };
        self.segments += 1;
        // Tests queued for the old segment are void. The blocks after the change are the ones
        // that revealed it: they join the new segment at once (no value jumps back to the prior).
        self.queue = [None; 16];
        while self.seg.merged_end < self.head {
            self.merge_next();
        }
    }
}

/// xᵀ·M·x.
fn quadratic(x: &Vecp, m: &Mat, n: usize) -> f64 {
    let u = mul_vec(m, x, n);
    (0..n).map(|i| x[i] * u[i]).sum()
}

/// The change of the set S that best explains Δ (u = V⁻¹Δ): x_S = (V⁻¹_SS)⁻¹ u_S, and its
/// covariance (V⁻¹_SS)⁻¹, in full-size vectors and matrices (zero off the set).
fn set_change(u: &Vecp, vinv: &Mat, set: &[bool; PMAX], n: usize) -> Option<(Vecp, Mat)> {
    let mut idx = [0usize; PMAX];
    let mut k = 0;
    for i in (0..n).filter(|&i| set[i]) {
        idx[k] = i;
        k += 1;
    }
    let idx = &idx[..k];
    let mut sub = Mat::zeros();
    let mut us = Vecp::zeros();
    for (a, &i) in idx.iter().enumerate() {
        us[a] = u[i];
        for (b, &j) in idx.iter().enumerate() {
            sub[(a, b)] = vinv[(i, j)];
        }
    }
    let inv = spd_inverse(&sub, k)?;
    let x = mul_vec(&inv, &us, k);
    let mut change = Vecp::zeros();
    let mut cov = Mat::zeros();
    for (a, &i) in idx.iter().enumerate() {
        change[i] = x[a];
        for (b, &j) in idx.iter().enumerate() {
            cov[(i, j)] = inv[(a, b)];
        }
    }
    Some((change, cov))
}

/// u_Sᵀ (V⁻¹_SS)⁻¹ u_S: the part of Δᵀ V⁻¹ Δ a free change of the set S explains.
/// Also returns the fitted change of parameter `of` within the set.
fn explained(u: &Vecp, vinv: &Mat, set: &[bool; PMAX], n: usize, of: usize) -> (f64, f64) {
    match set_change(u, vinv, set, n) {
        Some((x, _)) => ((0..n).filter(|&i| set[i]).map(|i| u[i] * x[i]).sum(), x[of]),
        None => (0.0, 0.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A block of a three-parameter linear regression y = θ + e with unit information per
    /// parameter and Gaussian noise (σ 1 per block), plus an impulse `kick` in the first equation.
    fn block(t0_s: f64, theta: [f64; 3], rng: &mut u64, kick: f64) -> BlockStats {
        let mut b = BlockStats::empty(t0_s);
        b.t1_s = t0_s + 0.5;
        b.valid = true;
        let info = 1e4; // σ of a one-block estimate: 1 %
        for i in 0..3 {
            b.a[(i, i)] = info;
            b.m[(i, i)] = info;
            b.c[i] = info * theta[i] + info.sqrt() * gaussian(rng) + if i == 0 { kick } else { 0.0 };
        }
        b
    }

    fn gaussian(state: &mut u64) -> f64 {
        let mut uniform = || {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u1, u2) = (uniform(), uniform());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn run(kick_at: usize, kick: f64, step_at: usize) -> Tracker {
        run_with(kick_at, kick, step_at, Mat::zeros())
    }

    fn run_with(kick_at: usize, kick: f64, step_at: usize, systematic: Mat) -> Tracker {
        let mut tr = Tracker::new(3, 0.5, 2, 3600, 1e-7);
        tr.set_systematic(systematic);
        let mut rng = 0x9e37_79b9_7f4a_7c15;
        for k in 0..400 {
            let theta = if k >= step_at { [0.9, 1.0, 1.0] } else { [1.0; 3] };
            let kick = if k == kick_at { kick } else { 0.0 };
            tr.push_block(block(k as f64 * 0.5, theta, &mut rng, kick));
            while tr.work().is_some() {}
        }
        tr
    }

    /// One block with a 60σ impulse (a large lump landing on the deck) fires the one-block test,
    /// but the data after it show no change: set aside, not a change, the estimate kept.
    #[test]
    fn an_impulse_that_does_not_persist_is_not_a_change() {
        let tr = run(200, 6000.0, usize::MAX);
        assert_eq!((tr.changes(), tr.transients()), (0, 1));
        let p = tr.posterior();
        assert!((p.theta[0] - 1.0).abs() < 3.0 * p.cov[(0, 0)].sqrt(), "{:?}", p.theta);
        // Set aside: the disturbed block and the rest of its guard.
        assert_eq!(
            run(200, 0.0, usize::MAX).posterior().blocks - p.blocks,
            GUARD_BLOCKS as u32
        );
    }

    /// A step of θ₀ by 10 σ of a block persists: a change of θ₀ alone.
    #[test]
    fn a_step_that_persists_is_a_change_of_the_right_parameter() {
        let tr = run(usize::MAX, 0.0, 200);
        assert_eq!((tr.changes(), tr.transients()), (1, 0));
        let p = tr.posterior();
        assert!((p.theta[0] - 0.9).abs() < 3.0 * p.cov[(0, 0)].sqrt(), "{:?}", p.theta);
        assert!((p.theta[1] - 1.0).abs() < 0.01 && (p.theta[2] - 1.0).abs() < 0.01);
    }

    /// The same step, where model error alone could make new data differ by 5 % in θ₀ (1σ): a
    /// difference model error explains is no change, and the estimate keeps what it knew.
    #[test]
    fn a_step_model_error_explains_is_not_a_change() {
        let mut systematic = Mat::zeros();
        systematic[(0, 0)] = 0.05 * 0.05;
        let tr = run_with(usize::MAX, 0.0, 200, systematic);
        assert_eq!(tr.changes(), 0);
        // A step of ten times that is a change again.
        let mut tr = Tracker::new(3, 0.5, 2, 3600, 1e-7);
        tr.set_systematic(systematic);
        let mut rng = 0x9e37_79b9_7f4a_7c15;
        for k in 0..400 {
            let theta = if k >= 200 { [0.5, 1.0, 1.0] } else { [1.0; 3] };
            tr.push_block(block(k as f64 * 0.5, theta, &mut rng, 0.0));
            while tr.work().is_some() {}
        }
        assert_eq!(tr.changes(), 1);
    }

    /// θ₀ breaks at block 1000, and from then on the data read θ₁ off by `bias` (relative), too
    /// little for the break's attribution and a young segment's tests; θ₂ steps at block 1200.
    /// Returns the changed parameters of each change found.
    fn break_with_a_bias_then_a_step(bias: f64) -> Vec<Vec<usize>> {
        let mut tr = Tracker::new(3, 0.5, 2, 3600, 1e-7);
        let mut springs = [false; PMAX];
        springs[..3].fill(true);
        tr.set_stiffness_params(springs);
        let mut rng = 0x9e37_79b9_7f4a_7c15;
        let mut found = Vec::new();
        for k in 0..1400 {
            let theta = match k {
                k if k < 1000 => [1.0, 1.0, 1.0],
                k if k < 1200 => [0.9, 1.0 + bias, 1.0],
                _ => [0.9, 1.0 + bias, 0.9],
            };
            tr.push_block(block(k as f64 * 0.5, theta, &mut rng, 0.0));
            // One item of work per frame, 20 frames per block: every queued window is tested.
            for e in (0..20).filter_map(|_| tr.work()) {
                found.push((0..3).filter(|&i| e.changed[i]).collect());
            }
        }
        found
    }

    /// A bias that raises a spring the segment holds (at light damping, a steady fit's twist
    /// away from the reference) is no change in time: tested against the estimate alone, the
    /// longer windows found it and freed θ₁. The step of θ₂ is found, and attributed to θ₂.
    #[test]
    fn a_difference_the_segment_showed_all_along_is_no_change() {
        assert_eq!(break_with_a_bias_then_a_step(0.015), vec![vec![0], vec![2]]);
    }

    /// The same difference as a loss of the held θ₁ (a second spring that broke with the first,
    /// which the first attribution missed) is found, before the step of θ₂.
    #[test]
    fn a_loss_the_attribution_missed_is_found() {
        let found = break_with_a_bias_then_a_step(-0.015);
        assert_eq!(found.first(), Some(&vec![0]));
        assert!(found[1].contains(&1), "{found:?}");
        assert_eq!(found.last(), Some(&vec![2]));
    }

    /// θ₀ breaks at block 50; the window folds into the prior 320 blocks later; θ₁ breaks 4
    /// blocks after the fold. The second change is θ₁'s alone: the fold's segment is young, but
    /// it did not begin at a change, so θ₀'s sizing since its break is kept.
    #[test]
    fn a_change_just_after_a_fold_keeps_what_was_known_before_it() {
        let mut tr = Tracker::new(3, 0.5, 2, 320, 1e-7);
        let mut rng = 0x9e37_79b9_7f4a_7c15;
        let mut found = Vec::new();
        let mut fold_at = None;
        for k in 0..500 {
            let theta = match (k, fold_at) {
                (k, _) if k < 50 => [1.0, 1.0, 1.0],
                (k, Some(f)) if k >= f + 4 => [0.9, 0.9, 1.0],
                _ => [0.9, 1.0, 1.0],
            };
            let (segments, changes) = (tr.segments(), tr.changes());
            tr.push_block(block(k as f64 * 0.5, theta, &mut rng, 0.0));
            for e in (0..20).filter_map(|_| tr.work()) {
                found.push((0..3).filter(|&i| e.changed[i]).collect::<Vec<_>>());
            }
            // A new segment without a change: the fold.
            if fold_at.is_none() && tr.segments() > segments && tr.changes() == changes {
                fold_at = Some(k);
            }
        }
        assert!(fold_at.is_some());
        assert_eq!(found, vec![vec![0], vec![1]]);
        let p = tr.posterior();
        assert!((p.theta[0] - 0.9).abs() < 3.0 * p.cov[(0, 0)].sqrt(), "{:?}", p.theta);
    }

    /// Twelve springs and a mass (the last parameter), noise-free blocks of σ 1 % each; at
    /// block 200 the mass steps by 10 % and the first spring by `loss`, and from then on model
    /// error reads the springs 2 % off, alternately high and low: 2.8σ of the attribution's data
    /// each, χ² 96 over the twelve, and within the drift's σ (3 %) at the new state, which the
    /// later tests count. Returns the changed parameters of each change found.
    fn load_step_with_spring_bias(loss: f64) -> Vec<Vec<usize>> {
        const N: usize = 13;
        let mut tr = Tracker::new(N, 0.5, 2, 3600, 1e-7);
        let mut springs = [false; PMAX];
        springs[..N - 1].fill(true);
        tr.set_stiffness_params(springs);
        let mut found = Vec::new();
        for k in 0..300 {
            let theta: [f64; N] = std::array::from_fn(|i| match (k >= 200, i) {
                (false, _) => 1.0,
                (true, i) if i == N - 1 => 0.9,
                (true, i) => 1.0 + if i % 2 == 0 { 0.02 } else { -0.02 } - if i == 0 { loss } else { 0.0 },
            });
            let mut b = BlockStats::empty(k as f64 * 0.5);
            b.t1_s = b.t0_s + 0.5;
            b.valid = true;
            let info = 1e4;
            for (i, t) in theta.iter().enumerate() {
                b.a[(i, i)] = info;
                b.m[(i, i)] = info;
                b.c[i] = info * t;
            }
            tr.push_block(b);
            let before = found.len();
            found.extend(
                (0..20)
                    .filter_map(|_| tr.work())
                    .map(|e| (0..N).filter(|&i| e.changed[i]).collect()),
            );
            if found.len() > before {
                let mut systematic = Mat::zeros();
                for i in 0..N - 1 {
                    systematic[(i, i)] = 0.03 * 0.03;
                }
                tr.set_systematic(systematic);
            }
        }
        found
    }

    /// Rounding that leaves a difference's covariance just short of definite (two springs the
    /// data barely see, correlated to 1 + 1e-12) is not a loss: before, a failed inversion
    /// counted every such difference, a zero one too, as a loss the attribution had missed.
    #[test]
    fn a_covariance_short_of_definite_by_rounding_hides_no_missed_loss() {
        let mut tr = Tracker::new(3, 0.5, 2, 320, 1e-7);
        tr.set_stiffness_params([true; PMAX]);
        let mut cov = Mat::zeros();
        let (barely_seen, mass) = (1e5, 3e-4);
        cov[(0, 0)] = barely_seen;
        cov[(1, 1)] = barely_seen;
        cov[(0, 1)] = barely_seen * (1.0 + 1e-12);
        cov[(1, 0)] = cov[(0, 1)];
        cov[(2, 2)] = mass;
        assert!(spd_inverse(&cov, 3).is_none());
        assert!(!tr.missed_loss(&Vecp::zeros(), &cov));
        // A loss that does stand out of it is still found.
        let mut lowered = Vecp::zeros();
        lowered[2] = -0.2;
        assert!(tr.missed_loss(&lowered, &cov));
    }

    /// A load step whose model error spreads over the springs, none of them beyond 3σ, frees the
    /// mass alone: the springs keep what was known. Before, the greedy attribution freed every
    /// spring (together they explain the χ²), and steady data then held them at the bias.
    #[test]
    fn a_load_step_frees_no_spring_its_data_do_not_show_changed() {
        assert_eq!(load_step_with_spring_bias(0.0), vec![vec![12]]);
        // A spring that breaks with the step (10 %) is freed with the mass.
        assert_eq!(load_step_with_spring_bias(0.1), vec![vec![0, 12]]);
    }

    /// Transient data set θ₀ to 1; then steady data biased by a calibration error read θ₀ 1 %
    /// high. Told that error's covariance (S = (1 %)²), the estimate keeps what the transient
    /// determined; not told, it follows the bias halfway.
    #[test]
    fn steady_data_do_not_move_what_only_their_bias_would() {
        let run = |steady_systematic: Mat| {
            let mut systematic = Mat::zeros();
            systematic[(0, 0)] = 0.01 * 0.01;
            let mut tr = Tracker::new(3, 0.5, 2, 3600, 1e-7);
            tr.set_systematic(systematic);
            tr.set_steady_systematic(steady_systematic);
            let mut rng = 0x9e37_79b9_7f4a_7c15;
            for k in 0..400 {
                let steady = k >= 200;
                let theta = if steady { [1.01, 1.0, 1.0] } else { [1.0; 3] };
                let mut b = block(k as f64 * 0.5, theta, &mut rng, 0.0);
                b.steady = steady;
                tr.push_block(b);
                while tr.work().is_some() {}
            }
            assert_eq!(tr.changes(), 0);
            tr.posterior().theta
        };
        let mut s = Mat::zeros();
        s[(0, 0)] = 0.01 * 0.01;
        let told = run(s);
        let untold = run(Mat::zeros());
        assert!((told[0] - 1.0).abs() < 0.001, "{told:?}");
        assert!(untold[0] - 1.0 > 0.003, "{untold:?}");
        assert!((told[1] - untold[1]).abs() < 1e-9, "{told:?} {untold:?}");
    }
}
