//! Random plausible screens, for tests that must hold on any screen and not only the paper's
//! (issue 13): a box of 5–40 t with inertia to match, four supports at asymmetric positions and
//! not in one plane, stiffnesses differing by support, an exciter anywhere within the box at
//! βz = 80–90°, Rayleigh b = 0.001–0.02, and plant errors within the screen file's
//! `[uncertainty]`.
//!
//! The draw is written as a screen file and read back through the same validation as any file,
//! so a drawn screen is one a person could have written. Which values are plausible is an
//! assumption scaled from the paper's screen (MODEL.md "Parameters"): the same proportions at
//! another size, a bounce mode of 2–3.2 Hz (the paper's is 2.4 Hz) and a running speed of
//! 12.5–16 Hz, so the suspension modes stay well below the exciter.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use springwatch_model::{ConfigError, ScreenParams};

use crate::scenario::Plant;

/// The paper's screen, the proportions every draw is scaled from (MODEL.md "Parameters").
const PAPER_MASS_KG: f64 = 18_900.0;
const PAPER_INERTIA_KG_M2: [f64; 3] = [35_200.0, 30_650.0, 32_600.0];
/// Support half-spans along x' and z', m.
const PAPER_HALF_SPAN_X_M: f64 = 2.4;
const PAPER_HALF_SPAN_Z_M: f64 = 1.8;
const PAPER_ALPHA: f64 = 0.02;

/// One drawn screen: its screen file and the plant errors (the scenario's `[plant]`).
#[derive(Debug, Clone)]
pub struct ScreenDraw {
    pub seed: u64,
    pub screen: ScreenParams,
    /// The screen file's text (what `screen` was read from).
    pub screen_toml: String,
    /// How the simulated plant departs from the screen file, within its `[uncertainty]`.
    pub plant: Plant,
}

impl ScreenDraw {
    /// The `[plant]` table of a scenario that simulates this draw's plant errors.
    pub fn plant_toml(&self) -> String {
        plant_toml(&self.plant)
    }
}

/// Draws screen number `seed` (deterministic).
pub fn draw(seed: u64) -> Result<ScreenDraw, ConfigError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5c4e_e000_0000_0000);
    let screen_toml = screen_toml(&mut rng, &format!("random-{seed}"));
    let screen = ScreenParams::from_toml_str(&screen_toml, &format!("random screen {seed}"))?;
    let plant = plant_errors(&mut rng, &screen);
    Ok(ScreenDraw {
        seed,
        screen,
        screen_toml,
        plant,
    })
}

/// The plant exactly as its screen file says (no model error).
pub fn nominal_plant() -> Plant {
    Plant {
        force_factor: 1.0,
        damping_factor: 1.0,
        inertia_factor: [1.0; 3],
        tach_phase_deg: 0.0,
        sensor_gain: None,
        sensor_gain_sigma: 0.0,
        sensor_misalignment_deg: 0.0,
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

fn log_uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + (hi.ln() - lo.ln()) * rng.random::<f64>()).exp()
}

/// The screen file of one draw.
fn screen_toml(rng: &mut ChaCha8Rng, name: &str) -> String {
    let mass_kg = log_uniform(rng, 5_000.0, 40_000.0);
    // Lengths scale as the cube root of the mass, inertia as mass × length².
    let scale = (mass_kg / PAPER_MASS_KG).cbrt();
    let inertia: [f64; 3] = std::array::from_fn(|a| {
        PAPER_INERTIA_KG_M2[a] * (mass_kg / PAPER_MASS_KG) * scale * scale * uniform(rng, 0.85, 1.2)
    });
    // Supports 1..4 at (−x, +z), (+x, +z), (−x, −z), (+x, −z), each span drawn on its own, and
    // up to ±0.1 m off the plane y' = 0.
    let signs = [(-1.0, 1.0), (1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)];
    let positions: Vec<[f64; 3]> = signs
        .iter()
        .map(|&(sx, sz)| {
            [
                sx * PAPER_HALF_SPAN_X_M * scale * uniform(rng, 0.8, 1.2),
                uniform(rng, -0.1, 0.1),
                sz * PAPER_HALF_SPAN_Z_M * scale * uniform(rng, 0.8, 1.2),
            ]
        })
        .collect();
    // Vertical stiffness from the bounce mode; supports differ by up to 1.5×.
    let bounce_hz = uniform(rng, 2.0, 3.2);
    let total_ky = mass_kg * (2.0 * std::f64::consts::PI * bounce_hz).powi(2);
    let ratios: [f64; 4] = std::array::from_fn(|_| uniform(rng, 1.0, 1.5));
    let ratio_sum: f64 = ratios.iter().sum();
    let stiffness: Vec<[f64; 3]> = ratios
        .iter()
        .map(|r| {
            let ky = total_ky * r / ratio_sum;
            // The paper's horizontal springs are 0.38 of its vertical ones.
            [ky * uniform(rng, 0.3, 0.5), ky, ky * uniform(rng, 0.3, 0.5)]
        })
        .collect();
    let speed_rad_s = 2.0 * std::f64::consts::PI * uniform(rng, 12.5, 16.0);
    // The paper's 1.8 MN on 18.9 t is 95 m/s² of exciter force per kg of box.
    let force_n = mass_kg * uniform(rng, 75.0, 100.0);
    // A force line at the throw angle δ to x' in the x'–y' plane, tilted out of it by 90° − βz;
    // a unit direction, written as the angles to the axes.
    let throw_rad = uniform(rng, 35.0, 55.0).to_radians();
    let beta_z_rad = uniform(rng, 80.0, 90.0).to_radians();
    let direction = [
        beta_z_rad.sin() * throw_rad.cos(),
        beta_z_rad.sin() * throw_rad.sin(),
        beta_z_rad.cos(),
    ];
    let direction_deg = direction.map(|c: f64| c.clamp(-1.0, 1.0).acos().to_degrees());
    let point_m = [
        uniform(rng, -1.0, 1.0) * PAPER_HALF_SPAN_X_M * scale,
        uniform(rng, -0.5, 0.5) * scale,
        uniform(rng, -1.0, 1.0) * PAPER_HALF_SPAN_Z_M * scale,
    ];
    let alpha = PAPER_ALPHA * uniform(rng, 0.5, 1.5);
    let beta = log_uniform(rng, 0.001, 0.02);

    let mut t = format!("# A random plausible screen (springwatch_producer::random_screen).\nname = \"{name}\"\n\n");
    t += &format!(
        "[body]\nmass_kg = {mass_kg:?}\ninertia_kg_m2 = [{:?}, {:?}, {:?}]\n\n",
        inertia[0], inertia[1], inertia[2]
    );
    for (p, k) in positions.iter().zip(&stiffness) {
        t += &format!(
            "[[support]]\nposition_m = [{:?}, {:?}, {:?}]\nstiffness_n_per_m = [{:?}, {:?}, {:?}]\n\n",
            p[0], p[1], p[2], k[0], k[1], k[2]
        );
    }
    t += &format!(
        "[exciter]\nforce_n = {force_n:?}\nspeed_rad_s = {speed_rad_s:?}\ndirection_deg = [{:?}, {:?}, {:?}]\npoint_m = [{:?}, {:?}, {:?}]\n\n",
        direction_deg[0], direction_deg[1], direction_deg[2], point_m[0], point_m[1], point_m[2]
    );
    t += &format!("[damping]\nalpha = {alpha:?}\nbeta = {beta:?}\n");
    t
}

/// Plant errors within the screen file's `[uncertainty]` (its 1σ values): force, damping,
/// inertia and tach phase uniform within ±1σ, each sensor's gain drawn by the simulation with
/// that σ, and the sensors' misalignment up to the stated angle.
fn plant_errors(rng: &mut ChaCha8Rng, screen: &ScreenParams) -> Plant {
    let u = screen.uncertainty;
    Plant {
        force_factor: 1.0 + u.force_rel * uniform(rng, -1.0, 1.0),
        damping_factor: 1.0 + u.damping_rel * uniform(rng, -1.0, 1.0),
        inertia_factor: std::array::from_fn(|_| 1.0 + u.inertia_rel * uniform(rng, -1.0, 1.0)),
        tach_phase_deg: u.tach_phase_deg * uniform(rng, -1.0, 1.0),
        sensor_gain: None,
        sensor_gain_sigma: u.sensor_gain_rel,
        sensor_misalignment_deg: u.sensor_misalignment_deg * uniform(rng, 0.0, 1.0),
    }
}

/// A scenario's `[plant]` table for `plant`.
pub fn plant_toml(plant: &Plant) -> String {
    let i = plant.inertia_factor;
    let mut t = format!(
        "[plant]\nforce_factor = {:?}\ndamping_factor = {:?}\ninertia_factor = [{:?}, {:?}, {:?}]\ntach_phase_deg = {:?}\nsensor_gain_sigma = {:?}\nsensor_misalignment_deg = {:?}\n",
        plant.force_factor,
        plant.damping_factor,
        i[0],
        i[1],
        i[2],
        plant.tach_phase_deg,
        plant.sensor_gain_sigma,
        plant.sensor_misalignment_deg
    );
    if let Some(g) = plant.sensor_gain {
        let gains: Vec<String> = g.iter().map(|x| format!("{x:?}")).collect();
        t += &format!("sensor_gain = [{}]\n", gains.join(", "));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    #[test]
    fn draws_are_deterministic_valid_and_within_the_stated_ranges() {
        for seed in 0..200 {
            let d = draw(seed).expect("a drawn screen is a valid screen file");
            assert_eq!(d.screen_toml, draw(seed).expect("again").screen_toml, "seed {seed}");
            let s = &d.screen;
            assert!((5_000.0..=40_000.0).contains(&s.body.mass_kg), "seed {seed}");
            let ky: Vec<f64> = s.supports.iter().map(|p| p.stiffness_n_per_m[1]).collect();
            let (lo, hi) = ky
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(lo, hi), &k| (lo.min(k), hi.max(k)));
            assert!(
                hi / lo <= 1.5 + 1e-12,
                "seed {seed}: support stiffness ratio {}",
                hi / lo
            );
            assert!(s.supports.iter().all(|p| p.position_m[1].abs() <= 0.1), "seed {seed}");
            let beta_z = s.exciter.direction_deg[2];
            assert!((80.0..=90.0).contains(&beta_z), "seed {seed}: βz {beta_z}");
            let d2: f64 = s.force_direction().iter().map(|c| c * c).sum();
            assert!(
                (d2 - 1.0).abs() < 1e-9,
                "seed {seed}: the force line is a unit direction"
            );
            assert!((0.001..=0.02).contains(&s.damping.beta), "seed {seed}");
            let u = s.uncertainty;
            let p = d.plant;
            assert!((p.force_factor - 1.0).abs() <= u.force_rel, "seed {seed}");
            assert!((p.damping_factor - 1.0).abs() <= u.damping_rel, "seed {seed}");
            assert!(
                p.inertia_factor.iter().all(|f| (f - 1.0).abs() <= u.inertia_rel),
                "seed {seed}"
            );
            assert!(p.tach_phase_deg.abs() <= u.tach_phase_deg, "seed {seed}");
        }
    }

    #[test]
    fn the_supports_are_not_in_one_plane_and_differ() {
        let d = draw(7).expect("draw");
        let y: Vec<f64> = d.screen.supports.iter().map(|p| p.position_m[1]).collect();
        assert!(y.iter().any(|&v| (v - y[0]).abs() > 1e-3), "{y:?}");
        let other = draw(8).expect("draw");
        assert_ne!(d.screen_toml, other.screen_toml);
    }

    #[test]
    fn the_plant_table_reads_back_as_a_scenario_plant() {
        let d = draw(3).expect("draw");
        let text = format!(
            "seed = 1\n[[phase]]\nkind = \"steady\"\nduration_s = 1.0\n{}",
            d.plant_toml()
        );
        let sc = Scenario::from_toml_str(&text, "test").expect("scenario");
        assert_eq!(sc.plant, d.plant);
    }
}
