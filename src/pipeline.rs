//! The pipeline settings file (`configs/pipeline.toml`): one table per process.

use std::path::Path;

use serde::Deserialize;
use springwatch_alarm::AlarmConfig;
use springwatch_estimator::EstimatorConfig;
use springwatch_model::config::{self, Checker, ConfigError};
use springwatch_mqtt::config::MqttConfig;

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub estimator: EstimatorConfig,
    pub alarm: AlarmConfig,
    pub mqtt: MqttConfig,
    pub hmi: springwatch_hmi::config::HmiSettings,
    /// How the estimator and the alarm process wait for their input.
    pub wake: springwatch_wire::wake::WakeSettings,
}

impl PipelineConfig {
    /// The file's settings, every value checked; defaults where the file is silent.
    pub fn load(path: &Path) -> Result<PipelineConfig, ConfigError> {
        let cfg: PipelineConfig = config::load_toml(path)?;
        cfg.validated(&path.display().to_string())
    }

    /// Settings TOML held in memory, checked as [`PipelineConfig::load`] does; `origin` names it
    /// in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<PipelineConfig, ConfigError> {
        let cfg: PipelineConfig = config::parse_toml(text, origin)?;
        cfg.validated(origin)
    }

    pub fn load_or_default(path: Option<&Path>) -> Result<PipelineConfig, ConfigError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(PipelineConfig::default()),
        }
    }

    fn validated(self, origin: &str) -> Result<PipelineConfig, ConfigError> {
        let mut c = Checker::new();
        self.estimator.check("estimator", &mut c);
        self.alarm.check("alarm", &mut c);
        self.mqtt.check("mqtt", &mut c);
        self.hmi.check("hmi", &mut c);
        c.within("wake.lead_us", self.wake.lead_us, 0.0, 100_000.0, "µs");
        c.within("wake.spin_max_us", self.wake.spin_max_us, 0.0, 100_000.0, "µs");
        c.finish(origin)?;
        Ok(self)
    }
}
