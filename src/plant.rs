//! The plant file (`configs/plant.toml`): the screens one edge PC serves, each with its screen
//! file, its data source and its baseline. `springwatch run --plant FILE` starts all of them
//! under one supervisor, with one MQTT bridge and one HMI for the PC.
//!
//! Every path in the file is relative to the file itself. Everything is checked when the file
//! is read: a screen file, scenario or baseline that cannot be used is named before any
//! process starts.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use springwatch_model::ScreenParams;
use springwatch_model::config::{self, Checker, ConfigError};
use springwatch_producer::Scenario;

/// Most screens one PC's plant file may list: a plant area has a handful to a few tens; beyond
/// this a typo (a pasted list) is likelier than a plant.
pub const MAX_SCREENS: usize = 64;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantFile {
    /// This PC's name (the Sparkplug edge node id unless `[mqtt] node` gives one).
    name: String,
    /// Where the alarm journals are kept, one per screen (`<screen>.alarms.jsonl`); default: a
    /// fresh directory per run.
    journal_dir: Option<PathBuf>,
    #[serde(default)]
    screen: Vec<ScreenEntry>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScreenEntry {
    /// The screen's name on the plant: its services are `springwatch/<name>/…`, its journal and
    /// its Sparkplug device carry it.
    name: String,
    /// Screen file; default: the scenario's, else the paper's SLK3661W.
    screen: Option<PathBuf>,
    /// A simulated screen: the producer runs this scenario.
    scenario: Option<PathBuf>,
    /// A recorded screen: the producer replays this recording (`springwatch record`).
    replay: Option<PathBuf>,
    /// The screen's frames come from a publisher of the plant's own (its acquisition): no
    /// producer is started for it.
    #[serde(default)]
    external: bool,
    /// The estimator runs commissioned with this baseline.
    baseline: Option<PathBuf>,
}

/// Where a screen's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ScreenSource {
    Scenario(PathBuf),
    Replay(PathBuf),
    External,
}

/// One screen of the plant file, checked, its paths resolved.
#[derive(Debug, Clone)]
pub struct PlantScreen {
    /// The screen file's parameters under the plant's name for it.
    pub params: ScreenParams,
    /// The screen file, if one was given (else the scenario's, else the embedded paper's).
    pub screen_file: Option<PathBuf>,
    pub source: ScreenSource,
    /// The scenario, for a simulated screen (its name and length are shown).
    pub scenario: Option<Scenario>,
    pub baseline: Option<PathBuf>,
}

impl PlantScreen {
    pub fn name(&self) -> &str {
        &self.params.name
    }
}

/// A plant file, checked.
#[derive(Debug, Clone)]
pub struct Plant {
    pub name: String,
    pub journal_dir: Option<PathBuf>,
    pub screens: Vec<PlantScreen>,
    /// The file, for the processes that read it again (the bridge, the HMI).
    pub path: PathBuf,
}

impl Plant {
    pub fn load(path: &Path) -> Result<Plant, ConfigError> {
        let origin = path.display().to_string();
        let file: PlantFile = config::load_toml(path)?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let resolve = |p: &Path| if p.is_absolute() { p.to_path_buf() } else { dir.join(p) };
        let mut c = Checker::new();
        // The PC's name is a Sparkplug edge node id, which forbids '/', '+' and '#'.
        if file.name.is_empty()
            || file.name.len() > 64
            || !file
                .name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
        {
            c.fail(
                "name",
                "a name of 1 to 64 letters, digits, '-' or '_'",
                format!("{:?}", file.name),
            );
        }
        if file.screen.is_empty() || file.screen.len() > MAX_SCREENS {
            c.fail(
                "screen",
                format!("1 to {MAX_SCREENS} [[screen]] tables"),
                file.screen.len(),
            );
        }
        let mut names = BTreeSet::new();
        let mut screens = Vec::new();
        for (i, e) in file.screen.iter().enumerate() {
            let key = |k: &str| format!("screen[{i}].{k}");
            if !names.insert(e.name.clone()) {
                c.fail(
                    key("name"),
                    "a name no other screen of the file has",
                    format!("{:?}", e.name),
                );
            }
            match screen_of(e, &resolve) {
                Ok(s) => screens.push(s),
                Err((k, allowed, found)) => c.fail(key(k), allowed, found),
            }
        }
        c.finish(&origin)?;
        Ok(Plant {
            name: file.name,
            journal_dir: file.journal_dir.as_deref().map(resolve),
            screens,
            path: path.to_path_buf(),
        })
    }

    pub fn screen(&self, name: &str) -> Option<&PlantScreen> {
        self.screens.iter().find(|s| s.name() == name)
    }

    /// A screen's alarm journal: `<dir>/<screen>.alarms.jsonl`, the directory given (the
    /// launcher's run directory), else the file's `journal_dir`, else the alarm process's
    /// default for the prefix and screen.
    pub fn journal_of(&self, screen: &str, dir: Option<&Path>, prefix: &str) -> PathBuf {
        match dir.or(self.journal_dir.as_deref()) {
            Some(d) => d.join(format!("{screen}.alarms.jsonl")),
            None => springwatch_alarm::process::default_journal(prefix, screen),
        }
    }
}

/// One entry checked: (key, what is allowed, what was found) if it cannot be used.
fn screen_of(
    e: &ScreenEntry,
    resolve: &dyn Fn(&Path) -> PathBuf,
) -> Result<PlantScreen, (&'static str, String, String)> {
    let source = match (&e.scenario, &e.replay, e.external) {
        (Some(s), None, false) => ScreenSource::Scenario(resolve(s)),
        (None, Some(r), false) => ScreenSource::Replay(resolve(r)),
        (None, None, true) => ScreenSource::External,
        _ => {
            return Err((
                "scenario",
                "exactly one source: scenario = FILE, replay = FILE or external = true".into(),
                "none or several".into(),
            ));
        }
    };
    let scenario = match &source {
        ScreenSource::Scenario(p) => {
            Some(Scenario::load(p).map_err(|err| ("scenario", "a scenario file".into(), err.to_string()))?)
        }
        ScreenSource::Replay(p) if !p.is_file() => {
            return Err((
                "replay",
                "a recording".into(),
                format!("{} (no such file)", p.display()),
            ));
        }
        _ => None,
    };
    let screen_file = e
        .screen
        .as_deref()
        .map(resolve)
        .or_else(|| scenario.as_ref().and_then(|s| s.screen.clone()));
    let loaded = match &screen_file {
        Some(p) => ScreenParams::load(p).map_err(|err| ("screen", "a screen file".into(), err.to_string()))?,
        None => ScreenParams::slk3661w(),
    };
    let params = loaded
        .renamed(&e.name, "the plant file")
        .map_err(|err| ("name", "a screen name".into(), err.to_string()))?;
    let baseline = e.baseline.as_deref().map(resolve);
    if let Some(b) = &baseline {
        let made_for = springwatch_estimator::baseline::Baseline::load(b)
            .map_err(|err| ("baseline", "a baseline file".into(), err.to_string()))?
            .screen;
        if made_for != params.name {
            return Err((
                "baseline",
                format!("a baseline made for screen `{}`", params.name),
                format!("{} (made for `{made_for}`)", b.display()),
            ));
        }
    }
    Ok(PlantScreen {
        params,
        screen_file,
        source,
        scenario,
        baseline,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).expect("write");
        p
    }

    #[test]
    fn the_shipped_plant_file_is_valid_and_names_its_screens() {
        let plant = Plant::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/plant.toml"))).expect("plant");
        assert!(plant.screens.len() >= 2);
        for s in &plant.screens {
            assert_eq!(plant.screen(s.name()).map(|p| p.name()), Some(s.name()));
        }
    }

    #[test]
    fn a_bad_plant_file_names_every_problem() {
        let dir = std::env::temp_dir().join(format!("sw-plant-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let p = write(
            &dir,
            "bad.toml",
            r#"name = "pc/1"
[[screen]]
name = "a"
external = true
[[screen]]
name = "a"
external = true
[[screen]]
name = "b c"
external = true
[[screen]]
name = "d"
[[screen]]
name = "e"
replay = "missing.swrec"
"#,
        );
        let err = Plant::load(&p).expect_err("refused").to_string();
        for k in [
            "name",
            "screen[1].name",
            "screen[2].name",
            "screen[3].scenario",
            "screen[4].replay",
        ] {
            assert!(err.contains(k), "{k} not named in: {err}");
        }
        let unknown = write(
            &dir,
            "unknown.toml",
            "name = \"pc\"\n[[screen]]\nname = \"a\"\nexternal = true\nspeed = 2\n",
        );
        assert!(
            Plant::load(&unknown)
                .expect_err("refused")
                .to_string()
                .contains("speed")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
