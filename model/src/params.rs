//! The screen file: body, supports, exciter, damping (MODEL.md "Parameters").
//!
//! `configs/slk3661w.toml` is the paper's Table 1 in this schema. Every value is validated once,
//! at load; a bad one is an error naming its key path and the allowed range.

use std::path::Path;

use serde::Deserialize;

use crate::config::{self, Checker, ConfigError};
use crate::springs::{SUPPORTS, SpringId};

/// One elastic support: where it sits and its three spring stiffnesses.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupportParams {
    /// Support point in the body frame (origin at the centre of mass), m.
    #[serde(deserialize_with = "crate::config::exact")]
    pub position_m: [f64; 3],
    /// Nominal stiffness of the springs along x', y', z', N/m.
    #[serde(deserialize_with = "crate::config::exact")]
    pub stiffness_n_per_m: [f64; 3],
}

/// The rigid screen box.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyParams {
    pub mass_kg: f64,
    /// Jx, Jy, Jz about the body axes through the centre of mass, kg·m².
    #[serde(deserialize_with = "crate::config::exact")]
    pub inertia_kg_m2: [f64; 3],
}

/// The pair of counter-rotating exciters (MODEL.md "Excitation").
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExciterParams {
    /// Force amplitude at the rated speed, N. Scales as Ω² (f = m_e·e·Ω²).
    pub force_n: f64,
    /// Rated exciter speed Ω, rad/s.
    pub speed_rad_s: f64,
    /// Angles βx, βy, βz of the force line to the body axes x', y', z', degrees. The force is
    /// `f·(cos βx, cos βy, cos βz)` as MODEL.md writes it (not renormalised).
    #[serde(deserialize_with = "crate::config::exact")]
    pub direction_deg: [f64; 3],
    /// Body-frame point the force acts at, m.
    #[serde(deserialize_with = "crate::config::exact")]
    pub point_m: [f64; 3],
}

/// Rayleigh damping `C = alpha·M + beta·K`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DampingParams {
    /// Mass-proportional coefficient a, 1/s.
    pub alpha: f64,
    /// Stiffness-proportional coefficient b, s.
    pub beta: f64,
}

/// How well the nominal model is known: a real screen's exciter force, damping, inertia,
/// sensor gains and tach phase are known only to a tolerance. The estimator uses this to
/// widen its σ when it runs uncommissioned (no baseline). All 1σ, relative unless stated.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UncertaintyParams {
    /// Exciter force amplitude, relative (0.03 = 3 %).
    pub force_rel: f64,
    /// Rayleigh damping coefficients a and b, relative.
    pub damping_rel: f64,
    /// Jx, Jy, Jz, relative.
    pub inertia_rel: f64,
    /// Each accelerometer's gain, relative.
    pub sensor_gain_rel: f64,
    /// Tachometer phase, degrees.
    pub tach_phase_deg: f64,
    /// Angle between each accelerometer's measuring axes and the body axes, degrees.
    pub sensor_misalignment_deg: f64,
}

impl Default for UncertaintyParams {
    fn default() -> Self {
        UncertaintyParams {
            force_rel: 0.03,
            damping_rel: 0.3,
            inertia_rel: 0.02,
            sensor_gain_rel: 0.02,
            tach_phase_deg: 0.5,
            sensor_misalignment_deg: 1.0,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScreenFile {
    #[serde(default)]
    name: Option<String>,
    body: BodyParams,
    support: Vec<SupportParams>,
    exciter: ExciterParams,
    damping: DampingParams,
    #[serde(default)]
    uncertainty: UncertaintyParams,
}

/// A validated screen description.
#[derive(Debug, Clone, PartialEq)]
pub struct ScreenParams {
    /// Short name used in service names and reports (`name` key, else the file stem).
    pub name: String,
    pub body: BodyParams,
    pub supports: [SupportParams; SUPPORTS],
    pub exciter: ExciterParams,
    pub damping: DampingParams,
    pub uncertainty: UncertaintyParams,
}

/// Longest screen name: it is a path component of the iceoryx2 services and a Sparkplug device id.
pub const MAX_SCREEN_NAME_LEN: usize = 64;

/// A screen's name: what service names, node names, file names and Sparkplug ids all accept.
fn check_name(c: &mut Checker, key: &str, name: &str) {
    if name.is_empty()
        || name.len() > MAX_SCREEN_NAME_LEN
        || !name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
    {
        c.fail(
            key,
            format!("a name of 1 to {MAX_SCREEN_NAME_LEN} letters, digits, '-' or '_'"),
            format!("{name:?}"),
        );
    }
}

/// Farthest a support or the exciter may sit from the centre of mass, m (a screen is a few
/// metres; moment arms beyond this overflow K = Σ k·g·gᵀ).
const MAX_DISTANCE_M: f64 = 100.0;

/// The paper's screen (Table 1), the embedded default.
pub const SLK3661W_TOML: &str = include_str!("../../configs/slk3661w.toml");

impl ScreenParams {
    /// Loads and validates a screen file.
    pub fn load(path: &Path) -> Result<ScreenParams, ConfigError> {
        let origin = path.display().to_string();
        let file: ScreenFile = config::load_toml(path)?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "screen".to_string());
        Self::from_file(file, &origin, stem)
    }

    /// Parses and validates screen TOML held in memory; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ScreenParams, ConfigError> {
        let file: ScreenFile = config::parse_toml(text, origin)?;
        Self::from_file(file, origin, "screen".to_string())
    }

    /// The paper's SLK3661W screen.
    pub fn slk3661w() -> ScreenParams {
        match Self::from_toml_str(SLK3661W_TOML, "configs/slk3661w.toml (embedded)") {
            Ok(p) => p,
            // The embedded file is checked by a unit test; this cannot happen in a build
            // that passed its tests.
            Err(e) => panic!("embedded screen file is invalid: {e}"),
        }
    }

    /// The same screen under another name: one screen file serves every screen of its type on a
    /// plant, each under its own name (its services, journal and Sparkplug device carry it).
    pub fn renamed(&self, name: &str, origin: &str) -> Result<ScreenParams, ConfigError> {
        let mut c = Checker::new();
        check_name(&mut c, "name", name);
        c.finish(origin)?;
        Ok(ScreenParams {
            name: name.to_string(),
            ..self.clone()
        })
    }

    fn from_file(file: ScreenFile, origin: &str, fallback_name: String) -> Result<ScreenParams, ConfigError> {
        let mut c = Checker::new();
        let b = &file.body;
        // Bounded both ways: a tiny mass or inertia makes M⁻¹ overflow, a huge one ω²M.
        c.within("body.mass_kg", b.mass_kg, 1.0, 1.0e7, "kg");
        for (i, j) in b.inertia_kg_m2.iter().enumerate() {
            c.within(format!("body.inertia_kg_m2[{i}]"), *j, 1.0e-3, 1.0e10, "kg·m²");
        }
        if file.support.len() != SUPPORTS {
            c.fail(
                "support",
                format!("exactly {SUPPORTS} [[support]] tables, in order 1..4"),
                format!("{} table(s)", file.support.len()),
            );
        }
        for (i, s) in file.support.iter().enumerate() {
            for (a, p) in s.position_m.iter().enumerate() {
                c.within(
                    format!("support[{i}].position_m[{a}]"),
                    *p,
                    -MAX_DISTANCE_M,
                    MAX_DISTANCE_M,
                    "m",
                );
            }
            for (a, k) in s.stiffness_n_per_m.iter().enumerate() {
                // A coil spring of a screen is 10⁵–10⁸ N/m; beyond 10¹² K − ω²M loses its digits.
                c.within(format!("support[{i}].stiffness_n_per_m[{a}]"), *k, 0.0, 1.0e12, "N/m");
            }
        }
        check_suspension(&mut c, &file.support);
        let e = &file.exciter;
        // Bounded below: a force that underflows leaves no excitation (f / Ω² = 0).
        c.within("exciter.force_n", e.force_n, 1.0, 1.0e9, "N");
        // Bounded below: the static moment f / Ω² must stay a number.
        c.within("exciter.speed_rad_s", e.speed_rad_s, 1.0, 1.0e4, "rad/s");
        for (a, d) in e.direction_deg.iter().enumerate() {
            c.within(format!("exciter.direction_deg[{a}]"), *d, 0.0, 180.0, "degrees");
        }
        if e.direction_deg.iter().all(|d| d.is_finite()) {
            let norm: f64 = e
                .direction_deg
                .iter()
                .map(|d| d.to_radians().cos().powi(2))
                .sum::<f64>()
                .sqrt();
            if norm < 1e-6 {
                c.fail(
                    "exciter.direction_deg",
                    "angles whose direction cosines are not all zero (a force line needs a direction)",
                    format!("{:?}", e.direction_deg),
                );
            }
        }
        for (a, p) in e.point_m.iter().enumerate() {
            c.within(
                format!("exciter.point_m[{a}]"),
                *p,
                -MAX_DISTANCE_M,
                MAX_DISTANCE_M,
                "m",
            );
        }
        // The ranges a baseline allows (a damping beyond them is not a screen's, and a huge one
        // overflows C = a·M + b·K).
        c.within("damping.alpha", file.damping.alpha, 0.0, 100.0, "1/s");
        c.within("damping.beta", file.damping.beta, 0.0, 1.0, "s");
        let u = &file.uncertainty;
        c.within("uncertainty.force_rel", u.force_rel, 0.0, 1.0, "relative");
        c.within("uncertainty.damping_rel", u.damping_rel, 0.0, 1.0, "relative");
        c.within("uncertainty.inertia_rel", u.inertia_rel, 0.0, 1.0, "relative");
        c.within("uncertainty.sensor_gain_rel", u.sensor_gain_rel, 0.0, 1.0, "relative");
        c.within("uncertainty.tach_phase_deg", u.tach_phase_deg, 0.0, 90.0, "degrees");
        c.within(
            "uncertainty.sensor_misalignment_deg",
            u.sensor_misalignment_deg,
            0.0,
            10.0,
            "degrees",
        );
        let name = file.name.clone().unwrap_or(fallback_name);
        check_name(&mut c, "name", &name);
        c.finish(origin)?;
        let supports: [SupportParams; SUPPORTS] = match file.support.try_into() {
            Ok(s) => s,
            Err(_) => unreachable!("support count checked above"),
        };
        Ok(ScreenParams {
            name,
            body: file.body,
            supports,
            exciter: file.exciter,
            damping: file.damping,
            uncertainty: file.uncertainty,
        })
    }

    /// Nominal stiffnesses in spring order (k1x, k1y, k1z, …, k4z), N/m.
    pub fn stiffness_n_per_m(&self) -> [f64; 12] {
        let mut k = [0.0; 12];
        for s in SpringId::all() {
            k[s.index()] = self.supports[s.support() - 1].stiffness_n_per_m[s.axis().index()];
        }
        k
    }

    /// Nominal stiffness of one spring, N/m.
    pub fn spring_stiffness(&self, spring: SpringId) -> f64 {
        self.supports[spring.support() - 1].stiffness_n_per_m[spring.axis().index()]
    }

    /// The exciters' static moment m_e·e = f / Ω² at the rated point, kg·m.
    pub fn exciter_static_moment_kg_m(&self) -> f64 {
        self.exciter.force_n / self.exciter.speed_rad_s.powi(2)
    }

    /// Direction cosines of the force line, (cos βx, cos βy, cos βz).
    /// cos(90°) is 6e-17 in floating point; it is snapped to the exact zero it stands for, so
    /// that decoupled DOFs come out exactly zero rather than as rounding noise.
    pub fn force_direction(&self) -> [f64; 3] {
        self.exciter.direction_deg.map(|d| {
            let c = d.to_radians().cos();
            if c.abs() < 1e-12 { 0.0 } else { c }
        })
    }

    /// A copy with some springs scaled: `factors` are (spring, new stiffness / nominal).
    pub fn with_spring_factors(&self, factors: &[(SpringId, f64)]) -> ScreenParams {
        let mut p = self.clone();
        for (s, f) in factors {
            p.supports[s.support() - 1].stiffness_n_per_m[s.axis().index()] *= f;
        }
        p
    }

    /// A copy with the exciter's force line at other angles (degrees).
    pub fn with_direction_deg(&self, direction_deg: [f64; 3]) -> ScreenParams {
        let mut p = self.clone();
        p.exciter.direction_deg = direction_deg;
        p
    }
}

/// The springs must hold the box: every support carries at least one spring, and K = Σ k·g·gᵀ
/// has no direction without stiffness (a singular K leaves the box free to drift, and the
/// physics, the simulation and the estimator with it, degenerate).
fn check_suspension(c: &mut Checker, supports: &[SupportParams]) {
    let finite = supports
        .iter()
        .all(|s| s.position_m.iter().chain(&s.stiffness_n_per_m).all(|x| x.is_finite()));
    if !finite || supports.len() != SUPPORTS {
        return;
    }
    for (i, s) in supports.iter().enumerate() {
        if s.stiffness_n_per_m.iter().all(|k| *k <= 0.0) {
            c.fail(
                format!("support[{i}].stiffness_n_per_m"),
                "at least one spring with stiffness > 0 (a support without springs)",
                format!("{:?}", s.stiffness_n_per_m),
            );
        }
    }
    // Moments weighed against forces by the rms support distance, so that the test does not
    // depend on the screen's size.
    let arm = (supports
        .iter()
        .map(|s| nalgebra::Vector3::from(s.position_m).norm_squared())
        .sum::<f64>()
        / SUPPORTS as f64)
        .sqrt()
        .max(1e-9);
    let mut k = nalgebra::Matrix6::<f64>::zeros();
    for s in supports {
        let p = nalgebra::Vector3::from(s.position_m);
        for (axis, stiffness) in s.stiffness_n_per_m.iter().enumerate() {
            let mut g = crate::matrices::spring_line(&p, axis);
            for r in 3..6 {
                g[r] /= arm;
            }
            k.ger(*stiffness, &g, &g, 1.0);
        }
    }
    let eig = k.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if !(hi > 0.0 && lo > 1e-9 * hi) {
        c.fail(
            "support",
            "springs that hold the box in all six directions (K not singular)",
            format!("smallest stiffness eigenvalue {lo:.3e} of largest {hi:.3e}"),
        );
    }
}
