//! TOML loading and validation shared by every springwatch config file (screen, scenario,
//! pipeline settings, baselines): one error type that always names the key path, the allowed
//! range and the offending value, and collects every problem instead of stopping at the first.

use std::fmt;
use std::path::Path;

use serde::de::DeserializeOwned;

/// One bad value: where it is, what is allowed, what was found.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// Key path in the file, e.g. `support[2].stiffness_n_per_m[1]`.
    pub key: String,
    /// The allowed range or form, e.g. `a finite number >= 0 (N/m)`.
    pub allowed: String,
    /// What the file holds.
    pub found: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: must be {}", self.key, self.found, self.allowed)
    }
}

/// Why a config file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {origin}: {source}")]
    Io {
        origin: String,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax, a wrong type, a missing or unknown key.
    #[error("{origin}: at `{key}`: {message}")]
    Parse {
        origin: String,
        key: String,
        message: String,
    },
    /// Well-formed, but values out of range.
    #[error("{origin}: {} invalid value(s):\n  {}", problems.len(), join(problems))]
    Invalid { origin: String, problems: Vec<Problem> },
}

fn join(problems: &[Problem]) -> String {
    problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("\n  ")
}

impl ConfigError {
    /// The key paths this error names (for tests and for tools that point at a line).
    pub fn keys(&self) -> Vec<String> {
        match self {
            ConfigError::Io { .. } => Vec::new(),
            ConfigError::Parse { key, .. } => vec![key.clone()],
            ConfigError::Invalid { problems, .. } => problems.iter().map(|p| p.key.clone()).collect(),
        }
    }
}

/// Parses `text` as TOML into `T`; a failure names the key path where it happened.
pub fn parse_toml<T: DeserializeOwned>(text: &str, origin: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_string(),
        key: "(syntax)".to_string(),
        message: one_line(&e.to_string()),
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = e.path().to_string();
        ConfigError::Parse {
            origin: origin.to_string(),
            key: if key == "." { "(top level)".to_string() } else { key },
            message: one_line(&e.into_inner().to_string()),
        }
    })
}

/// A fixed-length array from a file, refusing extra or missing elements (the TOML reader fills
/// `[T; N]` from the first N and ignores the rest): `#[serde(deserialize_with = "exact")]`.
pub fn exact<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    let v: Vec<T> = serde::Deserialize::deserialize(d)?;
    let len = v.len();
    v.try_into()
        .map_err(|_| serde::de::Error::invalid_length(len, &format!("exactly {N} elements").as_str()))
}

/// [`exact`] for an array of arrays (`[[f64; 3]; 3]`): every level has its exact length.
pub fn exact_nested<'de, D, T, const N: usize, const M: usize>(d: D) -> Result<[[T; M]; N], D::Error>
where
    D: serde::Deserializer<'de>,
    T: serde::Deserialize<'de>,
{
    let rows: Vec<Vec<T>> = serde::Deserialize::deserialize(d)?;
    let n = rows.len();
    let mut out = Vec::with_capacity(n);
    for row in rows {
        let m = row.len();
        let row: [T; M] = row
            .try_into()
            .map_err(|_| serde::de::Error::invalid_length(m, &format!("rows of exactly {M} elements").as_str()))?;
        out.push(row);
    }
    out.try_into()
        .map_err(|_| serde::de::Error::invalid_length(n, &format!("exactly {N} rows").as_str()))
}

/// Reads and parses a TOML file.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| ConfigError::Io {
        origin: origin.clone(),
        source,
    })?;
    // Not `read_to_string`: its error does not say where the bad byte is.
    let text = String::from_utf8(bytes).map_err(|e| {
        let offset = e.utf8_error().valid_up_to();
        let line = 1 + e.as_bytes()[..offset].iter().filter(|b| **b == b'\n').count();
        ConfigError::Parse {
            origin: origin.clone(),
            key: "(encoding)".to_string(),
            message: format!("not UTF-8 text: invalid byte at line {line} (byte offset {offset})"),
        }
    })?;
    parse_toml(&text, &origin)
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Collects the problems of one file, then turns them into one error.
#[derive(Debug, Default)]
pub struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    pub fn new() -> Checker {
        Checker::default()
    }

    pub fn fail(&mut self, key: impl Into<String>, allowed: impl Into<String>, found: impl fmt::Display) {
        self.problems.push(Problem {
            key: key.into(),
            allowed: allowed.into(),
            found: found.to_string(),
        });
    }

    /// `value` must be finite and > 0.
    pub fn positive(&mut self, key: impl Into<String>, value: f64, unit: &str) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(key, format!("a finite number > 0 ({unit})"), value);
        }
    }

    /// `value` must be finite and >= 0.
    pub fn non_negative(&mut self, key: impl Into<String>, value: f64, unit: &str) {
        if !(value.is_finite() && value >= 0.0) {
            self.fail(key, format!("a finite number >= 0 ({unit})"), value);
        }
    }

    pub fn finite(&mut self, key: impl Into<String>, value: f64, unit: &str) {
        if !value.is_finite() {
            self.fail(key, format!("a finite number ({unit})"), value);
        }
    }

    /// `lo <= value <= hi`, finite.
    pub fn within(&mut self, key: impl Into<String>, value: f64, lo: f64, hi: f64, unit: &str) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.fail(key, format!("a finite number in [{lo}, {hi}] ({unit})"), value);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.problems.is_empty()
    }

    pub fn finish(self, origin: &str) -> Result<(), ConfigError> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                origin: origin.to_string(),
                problems: self.problems,
            })
        }
    }
}
