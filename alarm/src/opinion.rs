//! The model-free second opinion (the paper's approach, MODEL.md "Amplitude-change signs"): how
//! the support amplitudes at the exciter harmonic moved against a baseline, matched against the
//! pattern each failure would leave. The patterns are computed from the model for this screen
//! (its geometry and force line), never copied from the paper.
//!
//! The common change of each axis is removed first, so what is matched is the differential
//! pattern springs leave. A load on the deck is the one thing that must be taken out with the
//! model: it changes m but not J, so it moves the y amplitudes of the front supports against
//! the back ones exactly as a k2y & k4y loss does (the patterns have cosine 1). The change the
//! load alone would cause, at the mass the estimator reports, is subtracted; the springs' part
//! stays model-free.

use std::sync::Arc;

use springwatch_model::{OperatingPoint, ScreenModel, ScreenParams, SpringId, steady_state};

/// Steady estimates averaged for the baseline.
const BASELINE_ESTIMATES: usize = 20;
/// Smallest differential change (rms, relative) that counts as a pattern at all.
const MIN_CHANGE: f64 = 0.001;
/// Smallest cosine between measured and predicted pattern for a match.
const MIN_COSINE: f64 = 0.9;

#[derive(Debug, Clone)]
struct Pattern {
    name: Arc<str>,
    springs: u32,
    /// Unit vector of the differential relative amplitude change (12 channels).
    dir: [f64; 12],
}

/// What the amplitudes say.
#[derive(Debug, Clone, PartialEq)]
pub struct Opinion {
    /// "none" (no pattern), a failure ("k1y", "k1y & k3y"), or "unexplained" (a change that
    /// matches no failure pattern). Shared, so that a new opinion per estimate allocates nothing.
    pub name: Arc<str>,
    /// Bitmask of the springs (bit = spring index) it points at.
    pub springs: u32,
    pub cosine: f64,
    /// rms of the differential change, relative.
    pub change: f64,
}

impl Opinion {
    fn none(name: &Arc<str>) -> Opinion {
        Opinion {
            name: name.clone(),
            springs: 0,
            cosine: 0.0,
            change: 0.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct SecondOpinion {
    model: ScreenModel,
    patterns: Vec<Pattern>,
    /// Channels whose baseline amplitude is large enough for a relative change.
    usable: [bool; 12],
    sum: [f64; 12],
    mass_sum: f64,
    count: usize,
    /// Baseline amplitudes and the mass they were measured at.
    baseline: Option<([f64; 12], f64)>,
    current: Opinion,
    /// The names that are not patterns, made once.
    none_name: Arc<str>,
    unexplained_name: Arc<str>,
}

/// Relative amplitude changes of the twelve support axes with the common change of each axis
/// (x of the four supports, y, z) removed; channel order 1x 1y 1z 2x … 4z.
fn differential(rel: &[f64; 12], usable: &[bool; 12]) -> [f64; 12] {
    let mut out = [0.0; 12];
    for axis in 0..3 {
        let idx = (0..4).map(|s| 3 * s + axis).filter(|&c| usable[c]);
        let n = idx.clone().count();
        if n == 0 {
            continue;
        }
        let mean = idx.clone().map(|c| rel[c]).sum::<f64>() / n as f64;
        for c in idx {
            out[c] = rel[c] - mean;
        }
    }
    out
}

fn norm(v: &[f64; 12]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

impl SecondOpinion {
    pub fn new(screen: &ScreenParams) -> SecondOpinion {
        let model = ScreenModel::new(screen);
        let base = OperatingPoint::rated(&model);
        let amps = |op: &OperatingPoint| -> Option<[f64; 12]> {
            let a = steady_state(&model, op).ok()?.support_amplitudes(&model);
            Some(std::array::from_fn(|c| a[c / 3][c % 3]))
        };
        let a0 = amps(&base).unwrap_or([0.0; 12]);
        let amax = a0.iter().cloned().fold(0.0, f64::max);
        let usable: [bool; 12] = std::array::from_fn(|c| a0[c] > 0.01 * amax);
        let vertical: Vec<SpringId> = SpringId::vertical().collect();
        let mut sets: Vec<Vec<SpringId>> = vertical.iter().map(|s| vec![*s]).collect();
        for i in 0..vertical.len() {
            for j in i + 1..vertical.len() {
                sets.push(vec![vertical[i], vertical[j]]);
            }
        }
        let mut patterns = Vec::new();
        for set in sets {
            let mut op = base;
            for s in &set {
                op.stiffness_n_per_m[s.index()] *= 0.8;
            }
            let Some(a) = amps(&op) else { continue };
            let rel: [f64; 12] = std::array::from_fn(|c| if usable[c] { (a[c] - a0[c]) / a0[c] } else { 0.0 });
            let d = differential(&rel, &usable);
            let n = norm(&d);
            if n <= 0.0 {
                continue;
            }
            patterns.push(Pattern {
                name: set.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(" & ").into(),
                springs: set.iter().map(|s| 1u32 << s.index()).sum(),
                dir: d.map(|x| x / n),
            });
        }
        let none_name: Arc<str> = "none".into();
        SecondOpinion {
            model,
            patterns,
            usable,
            sum: [0.0; 12],
            mass_sum: 0.0,
            count: 0,
            baseline: None,
            current: Opinion::none(&none_name),
            none_name,
            unexplained_name: "unexplained".into(),
        }
    }

    /// Healthy support amplitudes at total mass m (the load's own effect).
    fn healthy_amplitudes(&self, mass_kg: f64) -> Option<[f64; 12]> {
        let mut op = OperatingPoint::rated(&self.model);
        op.mass_kg = mass_kg;
        let a = steady_state(&self.model, &op).ok()?.support_amplitudes(&self.model);
        Some(std::array::from_fn(|c| a[c / 3][c % 3]))
    }

    pub fn has_baseline(&self) -> bool {
        self.baseline.is_some()
    }

    /// Starts a new baseline from the next steady estimates (after commissioning or repair).
    pub fn reset_baseline(&mut self) {
        self.baseline = None;
        self.sum = [0.0; 12];
        self.mass_sum = 0.0;
        self.count = 0;
        self.current = Opinion::none(&self.none_name);
    }

    pub fn current(&self) -> &Opinion {
        &self.current
    }

    /// Feeds the amplitudes of one steady estimate (m) and the total mass the estimator sees.
    /// `learn` says whether the plant may be taken as the reference now (no spring alarm).
    pub fn update(&mut self, amplitudes_m: &[f64; 12], mass_kg: f64, learn: bool) {
        if amplitudes_m.iter().all(|&a| a == 0.0) || amplitudes_m.iter().any(|a| !a.is_finite()) || !mass_kg.is_finite()
        {
            return;
        }
        let Some((base, base_mass)) = self.baseline else {
            if learn {
                for c in 0..12 {
                    self.sum[c] += amplitudes_m[c];
                }
                self.mass_sum += mass_kg;
                self.count += 1;
                if self.count >= BASELINE_ESTIMATES {
                    let n = self.count as f64;
                    self.baseline = Some((self.sum.map(|s| s / n), self.mass_sum / n));
                }
            }
            return;
        };
        let (Some(h), Some(h0)) = (self.healthy_amplitudes(mass_kg), self.healthy_amplitudes(base_mass)) else {
            return;
        };
        let rel: [f64; 12] = std::array::from_fn(|c| {
            if self.usable[c] && base[c] > 0.0 && h0[c] > 0.0 {
                (amplitudes_m[c] - base[c]) / base[c] - (h[c] - h0[c]) / h0[c]
            } else {
                0.0
            }
        });
        let d = differential(&rel, &self.usable);
        let change = norm(&d);
        if change < MIN_CHANGE {
            self.current = Opinion {
                change,
                ..Opinion::none(&self.none_name)
            };
            return;
        }
        // The best-matching pattern, if any cosine beats −∞ (none does with no patterns or NaN).
        let mut best: Option<&Pattern> = None;
        let mut best_cosine = f64::NEG_INFINITY;
        for p in &self.patterns {
            let cos = (0..12).map(|c| p.dir[c] * d[c]).sum::<f64>() / change;
            if cos > best_cosine {
                best = Some(p);
                best_cosine = cos;
            }
        }
        self.current = match best {
            Some(p) if best_cosine >= MIN_COSINE => Opinion {
                name: p.name.clone(),
                springs: p.springs,
                cosine: best_cosine,
                change,
            },
            _ => Opinion {
                name: self.unexplained_name.clone(),
                springs: 0,
                cosine: best_cosine,
                change,
            },
        };
    }

    /// Does the opinion agree with the model-based verdict (bitmask of springs alarmed)?
    pub fn agrees(&self, verdict_springs: u32) -> bool {
        if !self.has_baseline() {
            return true;
        }
        self.current.springs == verdict_springs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn amplitudes(screen: &ScreenParams, failed: &[(SpringId, f64)], load_kg: f64) -> [f64; 12] {
        let model = ScreenModel::new(screen);
        let mut op = OperatingPoint::rated(&model);
        for (s, f) in failed {
            op.stiffness_n_per_m[s.index()] *= f;
        }
        op.mass_kg += load_kg;
        let a = steady_state(&model, &op).expect("solve").support_amplitudes(&model);
        std::array::from_fn(|c| a[c / 3][c % 3])
    }

    fn trained(screen: &ScreenParams) -> SecondOpinion {
        let mut o = SecondOpinion::new(screen);
        let a0 = amplitudes(screen, &[], 0.0);
        for _ in 0..BASELINE_ESTIMATES {
            o.update(&a0, 18900.0, true);
        }
        assert!(o.has_baseline());
        o
    }

    #[test]
    fn each_single_and_double_failure_is_recognised_from_its_pattern() {
        let screen = ScreenParams::slk3661w().with_direction_deg([45.0, 45.0, 89.0]);
        let y: Vec<SpringId> = SpringId::vertical().collect();
        let mut o = trained(&screen);
        for s in &y {
            o.update(&amplitudes(&screen, &[(*s, 0.8)], 0.0), 18900.0, false);
            assert_eq!(&*o.current().name, s.to_string(), "{s}");
            assert!(o.agrees(1 << s.index()));
        }
        o.update(&amplitudes(&screen, &[(y[0], 0.75), (y[2], 0.8)], 0.0), 18900.0, false);
        assert_eq!(&*o.current().name, "k1y & k3y");
    }

    #[test]
    fn a_load_change_is_not_taken_for_a_spring() {
        let screen = ScreenParams::slk3661w();
        let mut o = trained(&screen);
        // Without the load taken out, 5 % on the deck looks exactly like k2y & k4y.
        o.update(&amplitudes(&screen, &[], 945.0), 18900.0, false);
        assert_eq!(&*o.current().name, "k2y & k4y", "{:?}", o.current());
        o.update(&amplitudes(&screen, &[], 945.0), 18900.0 + 945.0, false);
        assert_eq!(&*o.current().name, "none", "{:?}", o.current());
        assert!(o.agrees(0));
    }
}
