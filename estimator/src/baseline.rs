//! The commissioning baseline: what the nominal model misses on this plant, learned from a
//! healthy period (`springwatch commission`, [`crate::commission`]), and the reference the
//! estimator's changes are judged against. MODEL.md "Model errors dominate noise": one
//! accelerometer's gain off by 1 % moves a steady-state stiffness estimate by hundreds of points,
//! so a real plant is judged against its own commissioned state, never against the nameplate.
//!
//! The file is TOML, human-readable and documented in configs/README.md ("Baseline file"). What
//! the estimator uses from it:
//! - per support, the 3×3 correction `E` of its accelerometer triad: body-frame acceleration =
//!   E · measured (channel gains and misalignment);
//! - the exciter force factor and the tachometer's phase offset;
//! - Rayleigh `alpha` and, per spring group, the damping ratio `beta` (c = beta·k: a spring that
//!   loses stiffness loses its damping with it);
//! - Jx, Jy, Jz;
//! - the reference stiffness of every group and the reference mass, each with its σ.

use nalgebra::{Matrix3, SMatrix};
use serde::{Deserialize, Serialize};
use springwatch_model::config::{Checker, ConfigError};
use springwatch_model::{CHANNELS, DOF, SUPPORTS, ScreenModel, UncertaintyParams};

use crate::drift::{TERMS, Term};
use crate::layout::ParamLayout;

/// Version of the baseline file format.
pub const BASELINE_FORMAT: u32 = 1;

/// One support's accelerometer triad.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorCalibration {
    /// Support number, 1..4.
    pub support: u32,
    /// Body-frame acceleration = correction · measured (rows x', y', z').
    #[serde(deserialize_with = "springwatch_model::config::exact_nested")]
    pub correction: [[f64; 3]; 3],
    /// For reading: each channel's gain (measured / true along its own axis), x, y, z.
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub gain: [f64; 3],
    /// 1σ of the gains.
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub gain_sigma: [f64; 3],
    /// For reading: the angle between each channel's measuring axis and the body axis, degrees.
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub misalignment_deg: [f64; 3],
}

/// The exciter as the data see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExciterCalibration {
    /// True force / the screen file's force. Includes the common gain of all twelve
    /// accelerometers, which no data can tell from the force.
    pub force_factor: f64,
    pub force_factor_sigma: f64,
    /// The tachometer reads the exciter phase plus this, degrees.
    pub tach_phase_offset_deg: f64,
    pub tach_phase_offset_sigma_deg: f64,
}

/// Damping of one spring group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupDamping {
    /// Group name as the estimator reports it ("k1y", "k1x+k2x").
    pub group: String,
    /// Stiffness-proportional damping, s (the screen file's Rayleigh beta for this group).
    pub beta_s: f64,
    pub beta_sigma_s: f64,
    /// Whether the data determined it (else it stayed at the screen file's value).
    pub determined: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DampingCalibration {
    /// Mass-proportional Rayleigh coefficient, 1/s.
    pub alpha_per_s: f64,
    pub alpha_sigma_per_s: f64,
    pub group: Vec<GroupDamping>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InertiaCalibration {
    /// Jx, Jy, Jz, kg·m².
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub inertia_kg_m2: [f64; 3],
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub sigma_kg_m2: [f64; 3],
    #[serde(deserialize_with = "springwatch_model::config::exact")]
    pub determined: [bool; 3],
}

/// The reference a change is measured from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupReference {
    pub group: String,
    /// What the commissioned estimator reported for this group at the end of the healthy
    /// period, N/m.
    pub stiffness_n_per_m: f64,
    pub sigma_n_per_m: f64,
    /// The commissioning fit's own value (all data, transients included), N/m: a cross-check.
    pub fit_stiffness_n_per_m: f64,
    pub fit_sigma_n_per_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    /// Total mass at commissioning as the commissioned estimator saw it, kg. The fit itself holds
    /// the mass at the screen file's value: the data cannot tell a heavier screen from a weaker
    /// force and softer springs, and changes are relative anyway.
    pub mass_kg: f64,
    pub mass_sigma_kg: f64,
    pub group: Vec<GroupReference>,
}

/// What the commissioning data were.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataSummary {
    /// "recording FILE" or "live prefix P".
    pub source: String,
    pub duration_s: f64,
    pub steady_s: f64,
    pub transient_s: f64,
    /// Run-ups and coast-downs found.
    pub transients: u32,
    /// rms of the twelve channels' rigid-body residual after calibration, relative to the rms
    /// acceleration (before: what the nominal sensors left).
    pub rigid_residual_rel_before: f64,
    pub rigid_residual_rel_after: f64,
    /// Iterations of the joint fit.
    pub iterations: u32,
}

/// A whole baseline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Baseline {
    pub format: u32,
    /// The screen file's `name` this baseline belongs to.
    pub screen: String,
    /// When it was made, Unix seconds.
    pub created_unix_s: u64,
    pub data: DataSummary,
    pub exciter: ExciterCalibration,
    pub damping: DampingCalibration,
    pub inertia: InertiaCalibration,
    pub sensor: Vec<SensorCalibration>,
    pub reference: Reference,
}

/// The calibrated model as the estimator applies it (from a [`Baseline`], or nominal).
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// Per support: body-frame acceleration = correction · measured.
    pub correction: [Matrix3<f64>; SUPPORTS],
    /// Generalised force = force_shape · m_e·e·Ω² · (force_sin · sin ψ + force_cos · cos ψ),
    /// ψ the tachometer's angle: a factor f and phase offset δ give f·(cos δ, −sin δ).
    pub force_sin: f64,
    pub force_cos: f64,
    pub rayleigh_alpha: f64,
    /// Stiffness-proportional damping per spring group (layout order), s.
    pub group_beta: Vec<f64>,
    pub inertia_kg_m2: [f64; 3],
    /// How well the sensor corrections are known (1σ): gain, relative, and axes, rad.
    pub gain_tolerance_rel: f64,
    pub misalignment_tolerance_rad: f64,
}

/// Smallest sensor tolerance assumed after commissioning (relative, and rad).
pub const MIN_COMMISSIONED_TOLERANCE: f64 = 2e-4;

impl Calibration {
    /// The screen file's model, sensors taken as perfect but known only to the screen file's
    /// `[uncertainty]`.
    pub fn nominal(model: &ScreenModel, layout: &ParamLayout, u: &UncertaintyParams) -> Calibration {
        Calibration {
            correction: [Matrix3::identity(); SUPPORTS],
            force_sin: 1.0,
            force_cos: 0.0,
            rayleigh_alpha: model.rayleigh_alpha,
            group_beta: vec![model.rayleigh_beta; layout.groups.len()],
            inertia_kg_m2: model.inertia_kg_m2,
            gain_tolerance_rel: u.sensor_gain_rel,
            misalignment_tolerance_rad: u.sensor_misalignment_deg.to_radians(),
        }
    }

    /// The channel map of the calibrated sensors: measured = E⁻¹·G·q̈ (block-diagonal E). None
    /// if a correction is singular.
    pub fn channel_map(&self, model: &ScreenModel) -> Option<SMatrix<f64, CHANNELS, DOF>> {
        let g = model.channel_map();
        let mut out = SMatrix::<f64, CHANNELS, DOF>::zeros();
        for s in 0..SUPPORTS {
            let inv = self.correction[s].try_inverse()?;
            let rows = inv * g.fixed_rows::<3>(3 * s);
            out.fixed_rows_mut::<3>(3 * s).copy_from(&rows);
        }
        out.iter().all(|x| x.is_finite()).then_some(out)
    }
}

/// Why a baseline cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{origin}: {message}")]
    Mismatch { origin: String, message: String },
    #[error("writing {path}: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

impl Baseline {
    pub fn load(path: &std::path::Path) -> Result<Baseline, BaselineError> {
        let b: Baseline = springwatch_model::config::load_toml(path)?;
        b.validated(&path.display().to_string())
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<Baseline, BaselineError> {
        let b: Baseline = springwatch_model::config::parse_toml(text, origin)?;
        b.validated(origin)
    }

    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise: {e}\n"));
        format!(
            "# springwatch commissioning baseline (configs/README.md \"Baseline file\").\n\
             # Made by `springwatch commission`; the estimator reads it with --baseline.\n{body}"
        )
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), BaselineError> {
        std::fs::write(path, self.to_toml()).map_err(|source| BaselineError::Write {
            path: path.display().to_string(),
            source,
        })
    }

    fn validated(self, origin: &str) -> Result<Baseline, BaselineError> {
        let mut c = Checker::new();
        if self.format != BASELINE_FORMAT {
            c.fail(
                "format",
                format!("{BASELINE_FORMAT} (the format this build reads)"),
                self.format,
            );
        }
        let d = &self.data;
        c.non_negative("data.duration_s", d.duration_s, "s");
        c.non_negative("data.steady_s", d.steady_s, "s");
        c.non_negative("data.transient_s", d.transient_s, "s");
        c.non_negative(
            "data.rigid_residual_rel_before",
            d.rigid_residual_rel_before,
            "relative",
        );
        c.non_negative("data.rigid_residual_rel_after", d.rigid_residual_rel_after, "relative");
        c.within(
            "exciter.force_factor",
            self.exciter.force_factor,
            0.5,
            1.5,
            "factor of nominal",
        );
        c.within(
            "exciter.tach_phase_offset_deg",
            self.exciter.tach_phase_offset_deg,
            -30.0,
            30.0,
            "degrees",
        );
        // The σ are reported, and the sensors' set the fault monitor's tolerance: each a
        // finite non-negative number (a NaN would silently disable a comparison).
        let sigma = |c: &mut Checker, key: String, v: f64, unit: &str| c.within(key, v, 0.0, 1e12, unit);
        sigma(
            &mut c,
            "exciter.force_factor_sigma".into(),
            self.exciter.force_factor_sigma,
            "factor",
        );
        sigma(
            &mut c,
            "exciter.tach_phase_offset_sigma_deg".into(),
            self.exciter.tach_phase_offset_sigma_deg,
            "degrees",
        );
        c.within("damping.alpha_per_s", self.damping.alpha_per_s, 0.0, 100.0, "1/s");
        sigma(
            &mut c,
            "damping.alpha_sigma_per_s".into(),
            self.damping.alpha_sigma_per_s,
            "1/s",
        );
        for (i, g) in self.damping.group.iter().enumerate() {
            c.within(format!("damping.group[{i}].beta_s"), g.beta_s, 0.0, 1.0, "s");
            sigma(&mut c, format!("damping.group[{i}].beta_sigma_s"), g.beta_sigma_s, "s");
        }
        for (i, j) in self.inertia.inertia_kg_m2.iter().enumerate() {
            c.positive(format!("inertia.inertia_kg_m2[{i}]"), *j, "kg·m²");
            sigma(
                &mut c,
                format!("inertia.sigma_kg_m2[{i}]"),
                self.inertia.sigma_kg_m2[i],
                "kg·m²",
            );
        }
        if self.sensor.len() != SUPPORTS {
            c.fail("sensor", "four entries, one per support", self.sensor.len());
        }
        for (i, s) in self.sensor.iter().enumerate() {
            if s.support as usize != i + 1 {
                c.fail(format!("sensor[{i}].support"), format!("{}", i + 1), s.support);
            }
            let m = Matrix3::from_fn(|r, k| s.correction[r][k]);
            for r in 0..3 {
                for k in 0..3 {
                    let want = if r == k { (0.5, 2.0) } else { (-0.2, 0.2) };
                    c.within(
                        format!("sensor[{i}].correction[{r}][{k}]"),
                        m[(r, k)],
                        want.0,
                        want.1,
                        "factor",
                    );
                }
            }
            for a in 0..3 {
                c.within(format!("sensor[{i}].gain[{a}]"), s.gain[a], 0.5, 2.0, "factor");
                sigma(
                    &mut c,
                    format!("sensor[{i}].gain_sigma[{a}]"),
                    s.gain_sigma[a],
                    "factor",
                );
                c.within(
                    format!("sensor[{i}].misalignment_deg[{a}]"),
                    s.misalignment_deg[a],
                    0.0,
                    30.0,
                    "degrees",
                );
            }
            if m.determinant().abs() < 1e-3 {
                c.fail(
                    format!("sensor[{i}].correction"),
                    "an invertible matrix",
                    "a singular one",
                );
            }
        }
        c.positive("reference.mass_kg", self.reference.mass_kg, "kg");
        sigma(
            &mut c,
            "reference.mass_sigma_kg".into(),
            self.reference.mass_sigma_kg,
            "kg",
        );
        for (i, g) in self.reference.group.iter().enumerate() {
            c.within(
                format!("reference.group[{i}].stiffness_n_per_m"),
                g.stiffness_n_per_m,
                0.0,
                1e12,
                "N/m",
            );
            // A change is judged relative to the reference: zero would make every change
            // infinite (or the group silently never judged).
            if g.stiffness_n_per_m == 0.0 {
                c.fail(
                    format!("reference.group[{i}].stiffness_n_per_m"),
                    "a stiffness > 0 (changes are judged relative to it)",
                    g.stiffness_n_per_m,
                );
            }
            c.within(
                format!("reference.group[{i}].sigma_n_per_m"),
                g.sigma_n_per_m,
                0.0,
                1e12,
                "N/m",
            );
            // The fit's own values are a cross-check, reported as they are: finite.
            c.finite(
                format!("reference.group[{i}].fit_stiffness_n_per_m"),
                g.fit_stiffness_n_per_m,
                "N/m",
            );
            c.within(
                format!("reference.group[{i}].fit_sigma_n_per_m"),
                g.fit_sigma_n_per_m,
                0.0,
                1e12,
                "N/m",
            );
        }
        c.finish(origin)?;
        Ok(self)
    }

    /// The calibration for this screen's layout. Groups are matched by name: a baseline made
    /// for another screen (other groups) is refused.
    pub fn calibration(&self, layout: &ParamLayout, origin: &str) -> Result<Calibration, BaselineError> {
        let mismatch = |message: String| BaselineError::Mismatch {
            origin: origin.to_string(),
            message,
        };
        let mut group_beta = Vec::with_capacity(layout.groups.len());
        for g in &layout.groups {
            let d = self
                .damping
                .group
                .iter()
                .find(|d| d.group == g.name)
                .ok_or_else(|| mismatch(format!("no damping for spring group {} of this screen", g.name)))?;
            group_beta.push(d.beta_s);
        }
        for g in &layout.groups {
            if !self.reference.group.iter().any(|r| r.group == g.name) {
                return Err(mismatch(format!("no reference stiffness for spring group {}", g.name)));
            }
        }
        let delta = self.exciter.tach_phase_offset_deg.to_radians();
        let f = self.exciter.force_factor;
        // The sensors are known as well as commissioning measured their gains (3σ of the worst
        // channel the data determined); the same for the axes.
        let worst = self
            .sensor
            .iter()
            .flat_map(|s| s.gain_sigma)
            .filter(|g| g.is_finite() && *g > 1e-6 && *g < 0.005)
            .fold(0.0f64, f64::max);
        let tol = (3.0 * worst).max(MIN_COMMISSIONED_TOLERANCE);
        Ok(Calibration {
            correction: std::array::from_fn(|s| Matrix3::from_fn(|r, k| self.sensor[s].correction[r][k])),
            force_sin: f * delta.cos(),
            force_cos: -f * delta.sin(),
            rayleigh_alpha: self.damping.alpha_per_s,
            group_beta,
            inertia_kg_m2: self.inertia.inertia_kg_m2,
            gain_tolerance_rel: tol,
            misalignment_tolerance_rad: tol,
        })
    }

    /// How well commissioning determined each calibrated quantity (1σ), in the drift's terms
    /// and the fit's units (crate::drift::Term). A sensor's cross-axis entries are taken as
    /// known as well as the gain of their row's channel: the baseline keeps σ of the gains only.
    pub fn calibration_sigma(&self, layout: &ParamLayout, model: &ScreenModel) -> [f64; TERMS] {
        let gain = |c: usize| self.sensor.get(c / 3).map(|s| s.gain_sigma[c % 3]).unwrap_or(0.0);
        let per = |sigma: f64, nominal: f64| if nominal != 0.0 { sigma / nominal.abs() } else { 0.0 };
        std::array::from_fn(|k| match Term::of(k) {
            // Entry (r, c) takes measured c into body r: it is channel r's own mixing, fitted
            // from the same residual of channel r as its gain.
            Term::Correction { support, row, .. } => gain(3 * support + row),
            Term::Damping(g) => layout
                .groups
                .get(g)
                .and_then(|g| self.damping.group.iter().find(|d| d.group == g.name))
                .map(|d| per(d.beta_sigma_s, model.rayleigh_beta))
                .unwrap_or(0.0),
            Term::Inertia(a) => per(self.inertia.sigma_kg_m2[a], model.inertia_kg_m2[a]),
            Term::Alpha => per(self.damping.alpha_sigma_per_s, model.rayleigh_alpha),
            Term::ForceSin => self.exciter.force_factor_sigma,
            Term::ForceCos => self.exciter.force_factor.abs() * self.exciter.tach_phase_offset_sigma_deg.to_radians(),
        })
    }

    /// The reference stiffness (N/m) and σ of a group.
    pub fn reference_of(&self, group: &str) -> Option<(f64, f64)> {
        self.reference
            .group
            .iter()
            .find(|r| r.group == group)
            .map(|r| (r.stiffness_n_per_m, r.sigma_n_per_m))
    }
}
