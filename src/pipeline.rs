//! The pipeline settings file (`configs/pipeline.toml`): one table per process.

use std::path::Path;

use serde::Deserialize;
use springwatch_alarm::AlarmConfig;
use springwatch_estimator::EstimatorConfig;
use springwatch_model::config::{self, Checker, ConfigError};

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    pub estimator: EstimatorConfig,
    pub alarm: AlarmConfig,
}

impl PipelineConfig {
    /// The file's settings, every value checked; defaults where the file is silent.
    pub fn load(path: &Path) -> Result<PipelineConfig, ConfigError> {
        let cfg: PipelineConfig = config::load_toml(path)?;
        let mut c = Checker::new();
        cfg.estimator.check("estimator", &mut c);
        cfg.alarm.check("alarm", &mut c);
        c.finish(&path.display().to_string())?;
        Ok(cfg)
    }

    pub fn load_or_default(path: Option<&Path>) -> Result<PipelineConfig, ConfigError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(PipelineConfig::default()),
        }
    }
}
