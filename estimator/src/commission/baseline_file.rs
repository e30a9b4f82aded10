//! What commissioning hands on: the calibration the estimator applies, and the baseline file
//! (configs/README.md "Baseline file") from the fit and the reference run.

use springwatch_model::{CHANNELS, SUPPORTS, ScreenModel, ScreenParams};
use springwatch_wire::estimate::{ParamEstimate, StiffnessEstimate};

use super::Commissioning;
use super::parameters::Parameter;
use super::report::{ExciterFit, Fit, Quantity};
use crate::baseline::{
    BASELINE_FORMAT, Baseline, Calibration, DampingCalibration, DataSummary, ExciterCalibration, GroupDamping,
    GroupReference, InertiaCalibration, MIN_COMMISSIONED_TOLERANCE, Reference, SensorCalibration,
};
use crate::layout::ParamLayout;

impl Fit {
    /// The calibration the estimator applies.
    pub fn calibration(&self, model: &ScreenModel, layout: &ParamLayout) -> Calibration {
        let index = self.index;
        Calibration {
            correction: std::array::from_fn(|s| self.correction(s)),
            force_sin: self.p[index.force_sin()],
            force_cos: self.p[index.force_cos()],
            rayleigh_alpha: model.rayleigh_alpha * self.p[index.alpha()],
            group_beta: (0..layout.groups.len())
                .map(|g| model.rayleigh_beta * self.p[index.damping(g)] / self.p[index.stiffness(g)].max(1e-6))
                .collect(),
            inertia_kg_m2: std::array::from_fn(|a| model.inertia_kg_m2[a] * self.p[index.inertia(a)]),
            gain_tolerance_rel: self.sensor_tolerance(),
            misalignment_tolerance_rad: self.sensor_tolerance(),
        }
    }

    /// 3σ of the worst determined channel gain (as `Baseline::calibration` derives it).
    fn sensor_tolerance(&self) -> f64 {
        let worst = (0..CHANNELS)
            .map(|c| self.gain(c).sigma)
            .filter(|g| g.is_finite() && *g > 1e-6 && *g < 0.005)
            .fold(0.0f64, f64::max);
        (3.0 * worst).max(MIN_COMMISSIONED_TOLERANCE)
    }
}

impl Commissioning {
    /// The baseline file from the fit and the reference run's final estimate: `est` as
    /// published (the mass), `groups` each of the layout's groups (the references).
    pub fn baseline(
        &self,
        model: &ScreenModel,
        layout: &ParamLayout,
        screen: &ScreenParams,
        est: &StiffnessEstimate,
        groups: &[ParamEstimate],
        source: &str,
    ) -> Baseline {
        let fit = &self.fit;
        let ExciterFit {
            force_factor,
            tach_phase_offset_deg,
        } = fit.exciter();
        let q = fit.quantities(model, layout);
        let find = |quantity: Quantity| q.iter().find(|x| x.quantity == quantity);
        let sensor = (0..SUPPORTS)
            .map(|s| {
                let e = fit.correction(s);
                SensorCalibration {
                    support: s as u32 + 1,
                    correction: std::array::from_fn(|r| std::array::from_fn(|c| e[(r, c)])),
                    gain: std::array::from_fn(|a| fit.gain(3 * s + a).value),
                    gain_sigma: std::array::from_fn(|a| fit.gain(3 * s + a).sigma),
                    misalignment_deg: std::array::from_fn(|a| fit.misalignment_deg(3 * s + a)),
                }
            })
            .collect();
        let group = layout
            .groups
            .iter()
            .enumerate()
            .map(|(gi, g)| {
                let d = find(Quantity::DampingBeta { group: gi });
                GroupDamping {
                    group: g.name.clone(),
                    beta_s: self.calibration.group_beta[gi],
                    beta_sigma_s: d.map(|d| d.sigma).unwrap_or(0.0),
                    determined: d.is_some_and(|d| d.determined()),
                }
            })
            .collect();
        let alpha = fit.parameter(Parameter::Alpha);
        let reference = Reference {
            mass_kg: est.mass_kg.value,
            mass_sigma_kg: est.mass_kg.sigma,
            group: layout
                .groups
                .iter()
                .enumerate()
                .map(|(gi, g)| {
                    let k = fit.parameter(Parameter::Stiffness(gi));
                    GroupReference {
                        group: g.name.clone(),
                        stiffness_n_per_m: groups[gi].value,
                        sigma_n_per_m: groups[gi].sigma,
                        fit_stiffness_n_per_m: k.value * g.nominal_n_per_m,
                        fit_sigma_n_per_m: k.sigma * g.nominal_n_per_m,
                    }
                })
                .collect(),
        };
        Baseline {
            format: BASELINE_FORMAT,
            screen: screen.name.clone(),
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            data: DataSummary {
                source: source.to_string(),
                duration_s: self.summary.duration_s,
                steady_s: self.summary.steady_s,
                transient_s: self.summary.transient_s,
                transients: self.summary.transients,
                rigid_residual_rel_before: fit.residual_rel_before,
                rigid_residual_rel_after: fit.residual_rel_after,
                iterations: fit.iterations,
            },
            exciter: ExciterCalibration {
                force_factor: force_factor.value,
                force_factor_sigma: force_factor.sigma,
                tach_phase_offset_deg: tach_phase_offset_deg.value,
                tach_phase_offset_sigma_deg: tach_phase_offset_deg.sigma,
            },
            damping: DampingCalibration {
                alpha_per_s: self.calibration.rayleigh_alpha,
                alpha_sigma_per_s: alpha.sigma * model.rayleigh_alpha * alpha.value.signum().abs(),
                group,
            },
            inertia: InertiaCalibration {
                inertia_kg_m2: self.calibration.inertia_kg_m2,
                sigma_kg_m2: std::array::from_fn(|a| {
                    fit.parameter(Parameter::Inertia(a)).sigma * model.inertia_kg_m2[a]
                }),
                determined: std::array::from_fn(|a| {
                    find(Quantity::Inertia { axis: a }).is_some_and(|d| d.determined())
                }),
            },
            sensor,
            reference,
        }
    }
}
