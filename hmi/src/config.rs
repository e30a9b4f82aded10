//! HMI settings (`[hmi]` in the pipeline file; configs/README.md "HMI").

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::Deserialize;
use springwatch_model::config::Checker;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HmiSettings {
    /// Where the page is served. Loopback by default; any other address needs `allow_remote`.
    pub bind: String,
    /// Serve on an address other than loopback: every host that can reach it can read the page
    /// (unless `read_requires_login`) and try to log in.
    pub allow_remote: bool,
    /// Users who may act (acknowledge, shelve): TOML `[[user]] name, password_hash` (argon2).
    pub users_file: Option<PathBuf>,
    /// Reading needs a login too.
    pub read_requires_login: bool,
    /// A login lasts this long, s.
    pub session_ttl_s: f64,
    /// The trends' minute-by-minute history, kept across restarts; none: beside the alarm
    /// journal (`<journal>.hmi-history.jsonl`).
    pub history_file: Option<PathBuf>,
    /// How long that history is kept, days.
    pub history_days: f64,
}

impl Default for HmiSettings {
    fn default() -> HmiSettings {
        HmiSettings {
            bind: "127.0.0.1:8080".into(),
            allow_remote: false,
            users_file: None,
            read_requires_login: false,
            session_ttl_s: 8.0 * 3600.0,
            history_file: None,
            history_days: 7.0,
        }
    }
}

impl HmiSettings {
    pub fn check(&self, prefix: &str, c: &mut Checker) {
        let k = |n: &str| format!("{prefix}.{n}");
        match self.bind.parse::<SocketAddr>() {
            Ok(a) if !a.ip().is_loopback() && !self.allow_remote => c.fail(
                k("bind"),
                "a loopback address (127.0.0.1:PORT), or set allow_remote = true",
                &self.bind,
            ),
            Ok(_) => {}
            Err(_) => c.fail(k("bind"), "ADDRESS:PORT, such as 127.0.0.1:8080", &self.bind),
        }
        c.within(k("session_ttl_s"), self.session_ttl_s, 60.0, 7.0 * 86_400.0, "s");
        // A minute is about 150 bytes: a year is some 80 MB.
        c.within(k("history_days"), self.history_days, 1.0 / 24.0, 366.0, "days");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_remote_address_needs_an_explicit_setting() {
        let mut c = Checker::new();
        HmiSettings::default().check("hmi", &mut c);
        assert!(c.is_empty());
        let remote = HmiSettings {
            bind: "0.0.0.0:8080".into(),
            ..HmiSettings::default()
        };
        let mut c = Checker::new();
        remote.check("hmi", &mut c);
        let e = c.finish("t").expect_err("refused").to_string();
        assert!(e.contains("hmi.bind") && e.contains("allow_remote"), "{e}");
        let allowed = HmiSettings {
            allow_remote: true,
            ..remote
        };
        let mut c = Checker::new();
        allowed.check("hmi", &mut c);
        assert!(c.is_empty());
        let mut c = Checker::new();
        HmiSettings {
            bind: "localhost".into(),
            ..HmiSettings::default()
        }
        .check("hmi", &mut c);
        assert!(!c.is_empty());
    }
}
