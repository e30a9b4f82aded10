//! The ambient forcing of a running screen: material landing on the deck, and the exciter
//! orders a real drive adds (issue 15; MODEL.md "Suspension modes and what ambient data can
//! add": the ambient level is the largest unknown, and this model of it is an assumption).
//!
//! **Impacts** are a compound-Poisson impulse process, the way Krot et al. (Shock and
//! Vibration 2020, 8015465) model a screen's feed: lumps arrive at a rate set by the feed rate,
//! each with a random mass (Pareto: few large lumps carry much of the energy), and each gives
//! the deck the momentum it brings, m·v, within one sample. They land at random points of the
//! deck, so every impact also carries a moment r × F. The level follows the material on the
//! deck: the rate scales with the deck load, as the scenario's load changes move it.
//!
//! **Exciter orders** (2×, 3× the running speed) are forces along the exciter's line at a few
//! per cent of its first-order force (shaft and gear imperfections of a real drive).
//!
//! What real screens show, and what is assumed here (`configs/README.md` "Ambient forcing"):
//! feed rates of 100–2,000 t/h and lumps from grams to tens of kilograms are typical of
//! mineral screens; the impact speed (drop from the feed box plus the deck's own throw, a few
//! m/s), the lump-size tail, and the order levels are assumptions to be replaced by a plant's
//! own measurements.

use rand::RngExt;
use rand_distr::{Exp, StandardUniform};
use serde::Deserialize;
use springwatch_model::config::Checker;
use springwatch_model::{DOF, ScreenParams};

/// Most lumps per second accepted.
const MAX_RATE_PER_S: f64 = 1.0e5;
/// The impact rate follows the deck load up to this many times the nominal one.
const MAX_LOAD_SCALE: f64 = 10.0;

/// Material on the deck (the `[impacts]` section of a scenario).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Impacts {
    /// Feed rate, t/h.
    pub feed_t_per_h: f64,
    /// Mean lump mass, kg.
    pub lump_mass_kg: f64,
    /// Pareto tail index of the lump mass (> 2, so the force has a finite spectrum; the
    /// smaller, the more the large lumps dominate).
    pub size_tail_index: f64,
    /// Speed at which a lump meets the deck, m/s.
    pub impact_speed_m_s: f64,
    /// The deck plane, above the centre of mass, m.
    pub deck_height_m: f64,
    /// Horizontal impulse as a share of the vertical one (random direction in the deck plane).
    pub horizontal_share: f64,
    /// Material on the deck at this feed rate, kg: the rate scales with
    /// (this + the scenario's load changes) / this.
    pub deck_load_kg: f64,
}

impl Default for Impacts {
    fn default() -> Impacts {
        Impacts {
            feed_t_per_h: 400.0,
            lump_mass_kg: 0.5,
            size_tail_index: 2.5,
            impact_speed_m_s: 3.0,
            deck_height_m: 0.6,
            horizontal_share: 0.3,
            deck_load_kg: 1000.0,
        }
    }
}

impl Impacts {
    /// Lumps per second at the nominal deck load.
    pub fn rate_per_s(&self) -> f64 {
        self.feed_t_per_h * 1000.0 / 3600.0 / self.lump_mass_kg
    }

    /// E[J²] of one vertical impulse, (N·s)²: v² E[m²], with E[m²] of the Pareto mass.
    pub fn mean_square_impulse(&self) -> f64 {
        let a = self.size_tail_index;
        let m_min = self.lump_mass_kg * (a - 1.0) / a;
        let mean_sq_mass = a * m_min * m_min / (a - 2.0);
        self.impact_speed_m_s.powi(2) * mean_sq_mass
    }

    /// One-sided PSD of the vertical force, N²/Hz (white: 2 λ E[J²]).
    pub fn vertical_force_psd(&self) -> f64 {
        2.0 * self.rate_per_s() * self.mean_square_impulse()
    }

    pub fn check(&self, c: &mut Checker) {
        c.within("impacts.feed_t_per_h", self.feed_t_per_h, 0.0, 1.0e5, "t/h");
        c.within("impacts.lump_mass_kg", self.lump_mass_kg, 1e-4, 1.0e3, "kg");
        c.within("impacts.size_tail_index", self.size_tail_index, 2.05, 100.0, "");
        c.within("impacts.impact_speed_m_s", self.impact_speed_m_s, 0.0, 50.0, "m/s");
        c.within("impacts.deck_height_m", self.deck_height_m, -10.0, 10.0, "m");
        c.within("impacts.horizontal_share", self.horizontal_share, 0.0, 1.0, "");
        c.within("impacts.deck_load_kg", self.deck_load_kg, 1.0, 1.0e6, "kg");
        // At most 10⁵ lumps a second (10 per sample at 10 kHz): beyond that the impacts are a
        // continuous flow, which white `[ambient]` forcing models better and far cheaper.
        if self.rate_per_s() > MAX_RATE_PER_S && self.rate_per_s().is_finite() && self.feed_t_per_h <= 1.0e5 {
            c.fail(
                "impacts.feed_t_per_h",
                format!(
                    "at most {MAX_RATE_PER_S:.0} lumps/s with impacts.lump_mass_kg = {} kg",
                    self.lump_mass_kg
                ),
                self.feed_t_per_h,
            );
        }
    }
}

/// One exciter order (a `[[exciter_order]]` of a scenario).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExciterOrder {
    /// Multiple of the running speed (2, 3, …).
    pub order: u32,
    /// Amplitude as a share of the exciter's first-order force at the same speed.
    pub fraction: f64,
    /// Phase against the first order, degrees.
    #[serde(default)]
    pub phase_deg: f64,
}

impl ExciterOrder {
    pub fn check(&self, i: usize, c: &mut Checker) {
        if !(2..=20).contains(&self.order) {
            c.fail(format!("exciter_order[{i}].order"), "2 to 20", self.order);
        }
        c.within(format!("exciter_order[{i}].fraction"), self.fraction, 0.0, 0.5, "");
        c.finite(format!("exciter_order[{i}].phase_deg"), self.phase_deg, "°");
    }
}

/// The impact process of one run: where the deck is, and when the next lump lands.
#[derive(Debug, Clone)]
pub struct ImpactProcess {
    cfg: Impacts,
    /// Deck extent (x and z, m from the centre of mass): the supports' bounding box.
    x_m: (f64, f64),
    z_m: (f64, f64),
    dt_s: f64,
    /// Time to the next impact, s (at the nominal rate; the load scales the clock).
    until_next_s: f64,
}

impl ImpactProcess {
    pub fn new(cfg: Impacts, screen: &ScreenParams, dt_s: f64, rng: &mut impl RngExt) -> ImpactProcess {
        let xs = screen.supports.map(|s| s.position_m[0]);
        let zs = screen.supports.map(|s| s.position_m[2]);
        let span = |v: [f64; 4]| {
            (
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            )
        };
        let mut p = ImpactProcess {
            cfg,
            x_m: span(xs),
            z_m: span(zs),
            dt_s,
            until_next_s: 0.0,
        };
        p.until_next_s = p.interval(rng);
        p
    }

    /// The material on the deck at the configured feed rate, kg.
    pub fn nominal_deck_load_kg(&self) -> f64 {
        self.cfg.deck_load_kg
    }

    fn interval(&self, rng: &mut impl RngExt) -> f64 {
        match Exp::new(self.cfg.rate_per_s()) {
            Ok(exp) if self.cfg.rate_per_s() > 0.0 => rng.sample(exp),
            _ => f64::INFINITY,
        }
    }

    /// Adds the impacts landing during the next sample to `force` (generalised, 6 DOF).
    /// `deck_load_kg`: the material on the deck now (the rate scales with it).
    pub fn add(&mut self, deck_load_kg: f64, rng: &mut impl RngExt, force: &mut [f64; DOF]) {
        // Bounded at 10× the nominal load: a load change cannot make the impact count (and the
        // work per sample) unbounded.
        let scale = (deck_load_kg / self.cfg.deck_load_kg).clamp(0.0, MAX_LOAD_SCALE);
        // The process runs on a clock that goes `scale` times as fast: the rate scales.
        let mut left = self.dt_s * scale;
        while self.until_next_s <= left {
            left -= self.until_next_s;
            self.land(rng, force);
            self.until_next_s = self.interval(rng);
        }
        self.until_next_s -= left;
    }

    /// One lump: impulse m·v down the y axis (plus a horizontal share), within one sample, at a
    /// random deck point.
    fn land(&self, rng: &mut impl RngExt, force: &mut [f64; DOF]) {
        let c = &self.cfg;
        let a = c.size_tail_index;
        let m_min = c.lump_mass_kg * (a - 1.0) / a;
        let u: f64 = rng.sample::<f64, _>(StandardUniform).max(f64::MIN_POSITIVE);
        let mass_kg = m_min * u.powf(-1.0 / a);
        let impulse = mass_kg * c.impact_speed_m_s;
        let heading: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let f = [
            c.horizontal_share * impulse * heading.cos() / self.dt_s,
            -impulse / self.dt_s,
            c.horizontal_share * impulse * heading.sin() / self.dt_s,
        ];
        let r = [
            rng.random_range(self.x_m.0..=self.x_m.1),
            c.deck_height_m,
            rng.random_range(self.z_m.0..=self.z_m.1),
        ];
        let moment = [
            r[1] * f[2] - r[2] * f[1],
            r[2] * f[0] - r[0] * f[2],
            r[0] * f[1] - r[1] * f[0],
        ];
        for d in 0..3 {
            force[d] += f[d];
            force[d + 3] += moment[d];
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// The simulated impulses have the rate and the mean square the spectrum formula assumes
    /// (so the level README quotes is the level simulated), and the rate follows the load.
    #[test]
    fn rate_and_mean_square_impulse_match_the_formulas_and_scale_with_the_load() {
        let cfg = Impacts::default();
        let screen = ScreenParams::slk3661w();
        let dt = 1.0 / 10_240.0;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut p = ImpactProcess::new(cfg, &screen, dt, &mut rng);
        let seconds = 200.0;
        let (mut n, mut sum_sq) = (0u64, 0.0);
        for _ in 0..(seconds / dt) as usize {
            let mut f = [0.0; DOF];
            p.add(cfg.deck_load_kg, &mut rng, &mut f);
            if f[1] != 0.0 {
                n += 1;
                sum_sq += (f[1] * dt).powi(2);
            }
        }
        let rate = n as f64 / seconds;
        assert!(
            (rate / cfg.rate_per_s() - 1.0).abs() < 0.02,
            "{rate} vs {}",
            cfg.rate_per_s()
        );
        // A heavy tail converges slowly: 10 % on E[J²].
        let ms = sum_sq / n as f64;
        assert!(
            (ms / cfg.mean_square_impulse() - 1.0).abs() < 0.1,
            "{ms} vs {}",
            cfg.mean_square_impulse()
        );
        // Half the material on the deck, half the lumps.
        let mut half = 0u64;
        for _ in 0..(50.0 / dt) as usize {
            let mut f = [0.0; DOF];
            p.add(cfg.deck_load_kg / 2.0, &mut rng, &mut f);
            half += (f[1] != 0.0) as u64;
        }
        let half_rate = half as f64 / 50.0;
        assert!((half_rate / (cfg.rate_per_s() / 2.0) - 1.0).abs() < 0.05, "{half_rate}");
    }

    #[test]
    fn impacts_land_on_the_deck_and_carry_its_moment() {
        let cfg = Impacts {
            horizontal_share: 0.0,
            ..Impacts::default()
        };
        let screen = ScreenParams::slk3661w();
        let dt = 1.0 / 10_240.0;
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let p = ImpactProcess::new(cfg, &screen, dt, &mut rng);
        let xmax = screen
            .supports
            .iter()
            .map(|s| s.position_m[0].abs())
            .fold(0.0, f64::max);
        let zmax = screen
            .supports
            .iter()
            .map(|s| s.position_m[2].abs())
            .fold(0.0, f64::max);
        for _ in 0..1000 {
            let mut f = [0.0; DOF];
            p.land(&mut rng, &mut f);
            // Vertical force F at (x, h, z): moment (−z F, 0, x F).
            let (x, z) = (f[5] / f[1], -f[3] / f[1]);
            assert!(f[1] < 0.0 && f[4].abs() < 1e-6 * f[1].abs());
            assert!(x.abs() <= xmax + 1e-9 && z.abs() <= zmax + 1e-9, "({x}, {z})");
        }
    }
}
