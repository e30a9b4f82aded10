//! Shared by the multi-process tests: a private iceoryx2 prefix per test, children killed on
//! drop, bounded waits, and a check that nothing of the prefix is left behind.
#![allow(dead_code)]

pub mod web;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::{Duration, Instant};

use springwatch_wire::ipc::{IpcSettings, remove_run_resources, shm_files};

pub fn bin(name: &str) -> PathBuf {
    match name {
        "springwatch" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch")),
        "springwatch-producer" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch-producer")),
        "springwatch-estimator" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch-estimator")),
        "springwatch-alarm" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch-alarm")),
        "springwatch-mqtt" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch-mqtt")),
        "springwatch-hmi" => PathBuf::from(env!("CARGO_BIN_EXE_springwatch-hmi")),
        other => panic!("unknown binary {other}"),
    }
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn config(rel: &str) -> PathBuf {
    repo().join("configs").join(rel)
}

/// One test's processes and resources.
pub struct Run {
    pub prefix: String,
    pub settings: IpcSettings,
    pub dir: PathBuf,
    children: Vec<(String, Child)>,
}

impl Run {
    pub fn new(test: &str) -> Run {
        let short: String = test.chars().filter(|c| c.is_ascii_alphanumeric()).take(12).collect();
        let prefix = format!("t{}-{short}", std::process::id());
        let settings = IpcSettings::new(&prefix).expect("prefix");
        let dir = std::env::temp_dir().join(format!("springwatch-test-{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("test dir");
        Run {
            prefix,
            settings,
            dir,
            children: Vec::new(),
        }
    }

    /// Starts a binary with `--prefix` added; stdout and stderr go to files in the test dir.
    pub fn spawn(&mut self, label: &str, name: &str, args: &[&str]) -> usize {
        let out = std::fs::File::create(self.dir.join(format!("{label}.out"))).expect("stdout file");
        let err = std::fs::File::create(self.dir.join(format!("{label}.err"))).expect("stderr file");
        let child = Command::new(bin(name))
            .args(args)
            .args(["--prefix", &self.prefix])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        self.children.push((label.to_string(), child));
        self.children.len() - 1
    }

    pub fn pid(&self, i: usize) -> u32 {
        self.children[i].1.id()
    }

    pub fn signal(&self, i: usize, sig: libc::c_int) {
        // SAFETY: kill(2) on a child we spawned and have not reaped.
        unsafe {
            libc::kill(self.children[i].1.id() as libc::pid_t, sig);
        }
    }

    /// Waits for child i to exit, at most `limit` (then panics with its stderr).
    pub fn wait(&mut self, i: usize, limit: Duration) -> ExitStatus {
        let start = Instant::now();
        loop {
            if let Some(st) = self.children[i].1.try_wait().expect("try_wait") {
                return st;
            }
            if start.elapsed() > limit {
                let label = self.children[i].0.clone();
                panic!(
                    "{label} still running after {limit:?}; stderr:\n{}",
                    self.stderr(&label)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn stdout(&self, label: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{label}.out"))).unwrap_or_default()
    }

    pub fn stderr(&self, label: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{label}.err"))).unwrap_or_default()
    }

    /// The last JSON object a child printed on stdout.
    pub fn json(&self, label: &str) -> serde_json::Value {
        let out = self.stdout(label);
        let line = out
            .lines()
            .rev()
            .find(|l| l.trim_start().starts_with('{'))
            .unwrap_or_else(|| panic!("{label}: no JSON on stdout:\n{out}\nstderr:\n{}", self.stderr(label)));
        serde_json::from_str(line).expect("json")
    }

    /// Runs a command to completion with a time limit (no prefix added).
    pub fn output(&self, name: &str, args: &[&str], limit: Duration) -> Output {
        let mut child = Command::new(bin(name))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn");
        let start = Instant::now();
        loop {
            if child.try_wait().expect("try_wait").is_some() {
                return child.wait_with_output().expect("output");
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let o = child.wait_with_output().expect("output");
                panic!(
                    "{name} {args:?} timed out; stderr:\n{}",
                    String::from_utf8_lossy(&o.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Kills what is left, removes the run's iceoryx2 resources and asserts none remain.
    /// For runs whose processes all ended by themselves (`springwatch run` cleans its prefix up
    /// at the end): nothing of the prefix may be left *before* the harness cleans up.
    pub fn finish_clean(self) {
        let left = shm_files(&self.settings);
        assert!(
            left.is_empty() && !self.settings.root().exists(),
            "the run left iceoryx2 resources of {} behind: {left:?} (root exists: {})",
            self.prefix,
            self.settings.root().exists()
        );
        self.finish();
    }

    pub fn finish(mut self) {
        self.kill_all();
        remove_run_resources(&self.settings).expect("remove resources");
        let left = shm_files(&self.settings);
        assert!(
            left.is_empty(),
            "iceoryx2 resources of {} left behind: {left:?}",
            self.prefix
        );
        assert!(
            !self.settings.root().exists(),
            "root {} left behind",
            self.settings.root().display()
        );
        let _ = std::fs::remove_dir_all(&self.dir);
    }

    fn kill_all(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        self.children.clear();
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        self.kill_all();
        let _ = remove_run_resources(&self.settings);
    }
}

/// Whether the journal holds `action` on `source` by `operator`.
#[allow(dead_code)] // not every test binary asks
pub fn journalled(journal: &Path, source: &str, action: &str, operator: &str) -> bool {
    std::fs::read_to_string(journal).expect("journal").lines().any(|l| {
        l.contains(&format!("\"source\":\"{source}\""))
            && l.contains(&format!("\"action\":\"{action}\""))
            && l.contains(&format!("\"operator\":\"{operator}\""))
    })
}

pub fn exists(p: &Path) -> bool {
    p.exists()
}

/// A plant file for `run --plant` in the run's directory: PC `pc`, journals in `journals`, and
/// each screen the paper's screen file under its own name, running a shipped scenario
/// (`configs/scenarios/<scenario>.toml`).
pub fn plant_file(run: &Run, pc: &str, journals: &Path, screens: &[(&str, &str)]) -> PathBuf {
    let screen_file = config("slk3661w.toml");
    let mut text = format!("name = \"{pc}\"\njournal_dir = \"{}\"\n", journals.display());
    for (name, scenario) in screens {
        text.push_str(&format!(
            "[[screen]]\nname = \"{name}\"\nscreen = \"{}\"\nscenario = \"{}\"\n",
            screen_file.display(),
            config(&format!("scenarios/{scenario}.toml")).display()
        ));
    }
    let path = run.path("plant.toml");
    std::fs::write(&path, text).expect("plant file");
    path
}
