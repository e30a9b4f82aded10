//! Estimator settings (`[estimator]` in a pipeline file, `configs/README.md`). Defaults in code.

use serde::Deserialize;
use springwatch_model::config::{Checker, ConfigError};

use crate::modal_track::ModalConfig;

/// Tuning of the identification. Every value has a default; see `estimator/README.md` for why.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Corner of the state-variable filter's high-pass, Hz: removes offsets and the drift of
    /// integrating noisy accelerations twice, keeps the suspension modes (≈1.5–4.4 Hz).
    pub highpass_hz: f64,
    /// Target rate of the decimated regression, Hz (block-averaging by an integer factor).
    pub regression_rate_hz: f64,
    /// Length of one block of normal equations, s.
    pub block_s: f64,
    /// How often an estimate is published, s of stream time.
    pub publish_interval_s: f64,
    /// How long a block waits in the change detector before it joins the estimate, s.
    pub confirm_s: f64,
    /// The longest data window one estimate uses, s.
    pub max_window_s: f64,
    /// Prior 1σ of every parameter around nominal, relative (a weak regulariser).
    pub prior_sigma_rel: f64,
    /// A parameter counts as identifiable when its σ is at most this, relative to nominal …
    pub identifiable_sigma_rel: f64,
    /// … and when the change detector's longest window would find a change of this size in it
    /// (relative): a value the current data cannot see change is not vouched for, however
    /// well it was known before.
    pub detectable_change_rel: f64,
    /// False-change probability per test of the change detector.
    pub change_p_value: f64,
    /// Blocks whose mean exciter speed is below this fraction of rated carry no exciter
    /// information and are not used.
    pub min_speed_frac: f64,
    /// After a stream gap or a channel change the filters settle for this long, s.
    pub settle_s: f64,
    /// Systematic floor added in quadrature to every stiffness σ, relative to nominal.
    pub sigma_floor_rel: f64,
    /// Sensor-fault detection: probability that a healthy channel is flagged by one test (a
    /// frame or a coherent window); the thresholds are the χ² quantiles at this level.
    pub fault_p_value: f64,
    /// Window of the coherent (exciter-harmonic) residual test for small gain faults, s.
    pub fault_window_s: f64,
    /// A flagged channel whose residual stays clean this long is used again, s.
    pub readmit_s: f64,
    /// `[estimator.modal]`: tracking of the suspension modes from the ambient response.
    pub modal: ModalConfig,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            highpass_hz: 1.5,
            regression_rate_hz: 640.0,
            block_s: 0.5,
            publish_interval_s: 0.5,
            confirm_s: 1.0,
            max_window_s: 1800.0,
            prior_sigma_rel: 0.5,
            identifiable_sigma_rel: 0.01,
            detectable_change_rel: 0.03,
            change_p_value: 1e-7,
            min_speed_frac: 0.1,
            settle_s: 1.0,
            sigma_floor_rel: 0.001,
            fault_p_value: 1e-12,
            fault_window_s: 1.0,
            readmit_s: 30.0,
            modal: ModalConfig::default(),
        }
    }
}

impl EstimatorConfig {
    /// Checks every value; `prefix` is the table path, e.g. `estimator`.
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        c.within(k("highpass_hz"), self.highpass_hz, 0.05, 20.0, "Hz");
        c.within(k("regression_rate_hz"), self.regression_rate_hz, 100.0, 5000.0, "Hz");
        c.within(k("block_s"), self.block_s, 0.05, 10.0, "s");
        c.within(k("publish_interval_s"), self.publish_interval_s, 0.05, 3600.0, "s");
        c.within(k("confirm_s"), self.confirm_s, 0.0, 60.0, "s");
        c.within(k("max_window_s"), self.max_window_s, 10.0, 86400.0, "s");
        c.within(k("prior_sigma_rel"), self.prior_sigma_rel, 0.01, 10.0, "relative");
        c.within(
            k("identifiable_sigma_rel"),
            self.identifiable_sigma_rel,
            1e-4,
            1.0,
            "relative",
        );
        c.within(
            k("detectable_change_rel"),
            self.detectable_change_rel,
            1e-3,
            10.0,
            "relative",
        );
        c.within(k("change_p_value"), self.change_p_value, 1e-15, 0.1, "probability");
        c.within(
            k("min_speed_frac"),
            self.min_speed_frac,
            0.0,
            1.0,
            "fraction of rated speed",
        );
        c.within(k("settle_s"), self.settle_s, 0.0, 60.0, "s");
        c.within(k("sigma_floor_rel"), self.sigma_floor_rel, 0.0, 0.5, "relative");
        c.within(k("fault_p_value"), self.fault_p_value, 1e-300, 1e-3, "probability");
        c.within(k("fault_window_s"), self.fault_window_s, 0.05, 60.0, "s");
        c.within(k("readmit_s"), self.readmit_s, 0.0, 86400.0, "s");
        self.modal.check(&k("modal"), c);
        if self.block_s.is_finite() && self.max_window_s.is_finite() && self.max_window_s / self.block_s > 200_000.0 {
            c.fail(
                k("max_window_s"),
                "at most 200 000 blocks (max_window_s / block_s)",
                self.max_window_s,
            );
        }
    }

    pub fn validated(self, origin: &str) -> Result<EstimatorConfig, ConfigError> {
        let mut c = Checker::new();
        self.check("estimator", &mut c);
        c.finish(origin)?;
        Ok(self)
    }
}
