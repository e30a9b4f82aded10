//! The launcher's supervisor: the pipeline's three processes as [`Child`]ren of one
//! [`Supervisor`]. A child that dies is restarted with backoff (0.25 s doubling to 8 s) after the
//! run's stale iceoryx2 resources are cleaned up; a child that finished its work stays finished;
//! at the end they are stopped one after the other, the alarm first, and each run's summary line
//! is read back typed.

use std::collections::BTreeMap;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::de::DeserializeOwned;
use springwatch_wire::ipc::{self, IpcSettings};

use crate::daemons::read_summary_line;

/// The three children.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Role {
    Producer,
    Estimator,
    Alarm,
    /// The Sparkplug B bridge (`--mqtt`).
    Mqtt,
    /// The web view (`--hmi`).
    Hmi,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Producer => "producer",
            Role::Estimator => "estimator",
            Role::Alarm => "alarm",
            Role::Mqtt => "mqtt",
            Role::Hmi => "hmi",
        }
    }

    /// The producer ends at the end of its scenario and the estimator after the last frame,
    /// both with success; the alarm process and the bridge exit only when told to, so any exit
    /// of them is a death.
    fn finishes_on_its_own(self) -> bool {
        !matches!(self, Role::Alarm | Role::Mqtt | Role::Hmi)
    }
}

/// The wait before restart number `restarts + 1`: 0.25 s, doubling, at most 8 s.
pub fn restart_backoff(restarts: u32) -> Duration {
    Duration::from_millis((250u64 << restarts.min(5)).min(8000))
}

/// One supervised process and its history.
#[derive(Debug)]
pub struct Child {
    role: Role,
    /// The screen a pipeline child serves on a plant PC (`run --plant`); none for one screen.
    screen: Option<String>,
    args: Vec<String>,
    process: Option<std::process::Child>,
    restarts: u32,
    /// When to start again after a death (backoff).
    restart_at: Option<Instant>,
    /// Finished for good (the producer's scenario ended; the estimator saw the end).
    finished: bool,
    log_dir: PathBuf,
    /// Runs started so far; run `n` writes `<role>-<n>.out` and `<role>-<n>.log`.
    runs: u32,
    /// The child's pings (the systemd notify protocol), if it is watched.
    watchdog: Option<ChildWatchdog>,
    /// Runs killed for making no progress.
    hangs: u32,
}

/// How `springwatch run` watches a child's progress: the child pings a datagram socket of the
/// launcher's (`NOTIFY_SOCKET`, with `WATCHDOG_USEC`, exactly as systemd's `WatchdogSec=`
/// would), and a run that stays silent past the timeout is killed and restarted.
#[derive(Debug)]
struct ChildWatchdog {
    socket: UnixDatagram,
    path: PathBuf,
    /// No ping for this long after READY: hung.
    timeout: Duration,
    /// No READY for this long after the start: hung in start-up (a long journal is read then).
    startup_timeout: Duration,
    spawned_at: Instant,
    /// READY received, and the newest message.
    ready: bool,
    /// STOPPING received: no more pings will come.
    stopping: bool,
    last_heard: Instant,
}

impl ChildWatchdog {
    fn bind(path: PathBuf, timeout: Duration) -> anyhow::Result<ChildWatchdog> {
        let _ = std::fs::remove_file(&path);
        let socket =
            UnixDatagram::bind(&path).with_context(|| format!("binding the watchdog socket {}", path.display()))?;
        socket.set_nonblocking(true).context("watchdog socket")?;
        Ok(ChildWatchdog {
            socket,
            path,
            timeout,
            startup_timeout: STARTUP_TIMEOUT.max(timeout),
            spawned_at: Instant::now(),
            ready: false,
            stopping: false,
            last_heard: Instant::now(),
        })
    }

    /// Reads every message waiting; `drop_only` forgets them (those of a run that is over).
    fn drain(&mut self, drop_only: bool) {
        let mut buf = [0u8; 256];
        while let Ok(n) = self.socket.recv(&mut buf) {
            if drop_only {
                continue;
            }
            let text = String::from_utf8_lossy(&buf[..n]);
            for line in text.lines() {
                match line {
                    "READY=1" => {
                        self.ready = true;
                        self.last_heard = Instant::now();
                    }
                    "WATCHDOG=1" => self.last_heard = Instant::now(),
                    // An orderly stop has begun: it gets the stop's time, not the ping's.
                    "STOPPING=1" => {
                        self.stopping = true;
                        self.last_heard = Instant::now();
                    }
                    _ => {}
                }
            }
        }
    }

    fn restarted(&mut self) {
        self.drain(true);
        self.spawned_at = Instant::now();
        self.ready = false;
        self.stopping = false;
    }

    /// How long the child has been silent past what it may be, if it has.
    fn overdue(&self) -> Option<Duration> {
        let (since, limit) = if self.stopping {
            (self.last_heard, STOP_TIMEOUT.max(self.timeout))
        } else if self.ready {
            (self.last_heard, self.timeout)
        } else {
            (self.spawned_at, self.startup_timeout)
        };
        let silent = since.elapsed();
        (silent > limit).then_some(silent)
    }
}

impl Drop for ChildWatchdog {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The longest an orderly stop may take once STOPPING=1 is sent (the summary, the latency file).
const STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// The longest a child may take from its start to READY (it reads its journal or baseline).
const STARTUP_TIMEOUT: Duration = Duration::from_secs(30);

impl Child {
    pub fn new(role: Role, args: Vec<String>, log_dir: &Path) -> Child {
        Child {
            role,
            screen: None,
            args,
            process: None,
            restarts: 0,
            restart_at: None,
            finished: false,
            log_dir: log_dir.to_path_buf(),
            runs: 0,
            watchdog: None,
            hangs: 0,
        }
    }

    /// The child serves this screen of a plant PC: its logs, its socket and its name in the
    /// summaries carry the screen (`producer.screen-2`).
    pub fn of_screen(mut self, screen: &str) -> Child {
        self.screen = Some(screen.to_string());
        self
    }

    /// `producer`, or `producer.<screen>` on a plant PC.
    pub fn name(&self) -> String {
        match &self.screen {
            Some(s) => format!("{}.{s}", self.role.name()),
            None => self.role.name().to_string(),
        }
    }

    pub fn screen(&self) -> Option<&str> {
        self.screen.as_deref()
    }

    /// Watched: a run that sends no ping for `timeout` (after READY) is killed and restarted.
    /// `socket_dir` holds the notify socket (a short path: sockets are limited to 107 bytes).
    pub fn with_watchdog(mut self, socket_dir: &Path, timeout: Duration) -> anyhow::Result<Child> {
        let path = socket_dir.join(format!("{}.notify", self.name()));
        self.watchdog = Some(ChildWatchdog::bind(path, timeout)?);
        Ok(self)
    }

    pub fn hangs(&self) -> u32 {
        self.hangs
    }

    pub fn role(&self) -> Role {
        self.role
    }

    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    pub fn pid(&self) -> Option<u32> {
        self.process.as_ref().map(|p| p.id())
    }

    fn log_path(&self, run: u32, ext: &str) -> PathBuf {
        self.log_dir.join(format!("{}-{run}.{ext}", self.name()))
    }

    /// Starts a new run: stdout to `<role>-<n>.out`, stderr to `<role>-<n>.log`.
    pub fn spawn(&mut self) -> anyhow::Result<()> {
        self.runs += 1;
        let out = std::fs::File::create(self.log_path(self.runs, "out")).context("creating a child log")?;
        let err = std::fs::File::create(self.log_path(self.runs, "log")).context("creating a child log")?;
        let mut command = child_command(self.role)?;
        die_with_parent(&mut command);
        if let Some(w) = &mut self.watchdog {
            w.restarted();
            command
                .env("NOTIFY_SOCKET", &w.path)
                .env("WATCHDOG_USEC", w.timeout.as_micros().to_string())
                .env_remove("WATCHDOG_PID");
        }
        let process = command
            .args(&self.args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .with_context(|| format!("starting the {}", self.name()))?;
        tracing::info!(child = %self.name(), pid = process.id(), run = self.runs, "started");
        self.process = Some(process);
        self.restart_at = None;
        Ok(())
    }

    /// Reaps an exit (finished, or died: cleanup and restart scheduled), and restarts when the
    /// backoff is over.
    pub fn supervise(&mut self, settings: &IpcSettings) -> anyhow::Result<()> {
        if self.finished {
            return Ok(());
        }
        // Reaped first: a child that exited is not hung, however long ago it last pinged.
        if let Some(status) = self.try_reap().or_else(|| self.kill_if_hung()) {
            if status.success() && self.role.finishes_on_its_own() {
                self.finished = true;
                tracing::info!(child = %self.name(), "finished");
                return Ok(());
            }
            self.schedule_restart(status, settings);
        }
        if self.process.is_none() && self.restart_at.is_some_and(|t| Instant::now() >= t) {
            self.spawn()?;
        }
        Ok(())
    }

    /// A running child that stopped pinging is killed (SIGKILL: a stopped or spinning process
    /// would not act on SIGTERM); the reap that follows restarts it.
    fn kill_if_hung(&mut self) -> Option<ExitStatus> {
        let name = self.name();
        let (Some(w), Some(process)) = (&mut self.watchdog, &mut self.process) else {
            return None;
        };
        w.drain(false);
        let silent = w.overdue()?;
        self.hangs += 1;
        tracing::error!(
            child = %name,
            pid = process.id(),
            silent_ms = silent.as_millis() as u64,
            ready = w.ready,
            "child stopped making progress (no watchdog ping): killing it"
        );
        let _ = process.kill();
        let status = process.wait().ok();
        // Reaped here; the restart is scheduled as for any death.
        self.process = None;
        status
    }

    fn try_reap(&mut self) -> Option<ExitStatus> {
        let status = self.process.as_mut()?.try_wait().ok().flatten()?;
        self.process = None;
        Some(status)
    }

    /// Died: clean up what it left in shared memory, restart with backoff.
    fn schedule_restart(&mut self, status: ExitStatus, settings: &IpcSettings) {
        let _ = ipc::cleanup_dead_nodes(settings);
        let backoff = restart_backoff(self.restarts);
        self.restarts += 1;
        self.restart_at = Some(Instant::now() + backoff);
        tracing::warn!(
            child = %self.name(),
            status = %status,
            restart_in_ms = backoff.as_millis() as u64,
            "child died: restarting"
        );
    }

    /// Asks a running child to stop (SIGTERM, once: a second one makes it exit at once).
    pub fn terminate(&mut self) {
        let Some(process) = self.process.as_mut() else { return };
        // SAFETY: kill(2) on our own, not yet reaped child.
        unsafe {
            libc::kill(process.id() as libc::pid_t, libc::SIGTERM);
        }
    }

    /// Waits for a child told to stop ([`Child::terminate`]), then SIGKILL once `deadline` has
    /// passed.
    pub fn reap_by(&mut self, deadline: Instant) {
        let Some(process) = self.process.as_mut() else { return };
        while Instant::now() < deadline {
            if let Ok(Some(_)) = process.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = process.kill();
        let _ = process.wait();
        self.process = None;
    }

    /// The summary line of every run that printed one (a killed run prints none), typed; an
    /// error names the file if a line is not a `T`.
    pub fn summaries<T: DeserializeOwned>(&self) -> anyhow::Result<Vec<T>> {
        let mut summaries = Vec::new();
        for run in 1..=self.runs {
            let path = self.log_path(run, "out");
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading the {}'s output {}", self.name(), path.display()))?;
            let summary = read_summary_line(&text, &path).with_context(|| format!("the {}", self.name()))?;
            summaries.extend(summary);
        }
        Ok(summaries)
    }
}

/// The child gets SIGTERM when the launcher dies, however it dies (SIGKILL included): it stops
/// as on any SIGTERM, cleaning up its resources, instead of running on orphaned.
fn die_with_parent(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: getpid, prctl and getppid are async-signal-safe; nothing else runs between fork
    // and exec. The supervisor spawns from the thread that lives as long as the launcher
    // (PR_SET_PDEATHSIG follows the thread that forked).
    let launcher = unsafe { libc::getpid() };
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The launcher died before the prctl took effect: do not start orphaned.
            if libc::getppid() != launcher {
                return Err(std::io::Error::other("the launcher is gone"));
            }
            Ok(())
        });
    }
}

/// The command that starts a child: the dedicated binary beside this one if it is from the same
/// build, else this executable with the hidden subcommand (`cargo run` builds only `springwatch`).
fn child_command(role: Role) -> anyhow::Result<Command> {
    let me = std::env::current_exe().context("locating the springwatch executable")?;
    let sibling = me.with_file_name(format!("springwatch-{}", role.name()));
    let fresh = |p: &Path| -> bool {
        let (Ok(a), Ok(b)) = (
            std::fs::metadata(p).and_then(|m| m.modified()),
            std::fs::metadata(&me).and_then(|m| m.modified()),
        ) else {
            return false;
        };
        // Built together: within a minute of the launcher (or newer).
        a + Duration::from_secs(60) >= b
    };
    if sibling.is_file() && fresh(&sibling) {
        Ok(Command::new(sibling))
    } else {
        let mut c = Command::new(me);
        c.arg(role.name());
        Ok(c)
    }
}

/// The children of one run, in start order (consumers first), and where their pids go.
#[derive(Debug)]
pub struct Supervisor {
    children: Vec<Child>,
    settings: IpcSettings,
    pid_file: Option<PathBuf>,
}

impl Supervisor {
    /// No children yet: [`Supervisor::start_screens`], then [`Supervisor::add`].
    pub fn new(settings: IpcSettings, pid_file: Option<PathBuf>) -> Supervisor {
        Supervisor {
            children: Vec::new(),
            settings,
            pid_file,
        }
    }

    /// Starts every screen's alarm process and estimator, then, after 300 ms, the producers (a
    /// screen without one is fed by an external publisher): a first frame has somebody to go to.
    pub fn start_screens(&mut self, screens: Vec<(Child, Child, Option<Child>)>) -> anyhow::Result<()> {
        let mut producers = Vec::new();
        for (alarm, estimator, producer) in screens {
            for mut c in [alarm, estimator] {
                c.spawn()?;
                self.children.push(c);
            }
            producers.extend(producer);
        }
        if !producers.is_empty() {
            std::thread::sleep(Duration::from_millis(300));
        }
        for mut p in producers {
            p.spawn()?;
            self.children.push(p);
        }
        self.write_pids();
        Ok(())
    }

    /// Starts one more child (the bridge), supervised like the others and stopped after them.
    pub fn add(&mut self, mut child: Child) -> anyhow::Result<()> {
        child.spawn()?;
        self.children.push(child);
        self.write_pids();
        Ok(())
    }

    /// One round of supervision over every child; the pid file follows.
    pub fn supervise(&mut self) -> anyhow::Result<()> {
        for child in &mut self.children {
            child.supervise(&self.settings)?;
        }
        self.write_pids();
        Ok(())
    }

    /// The child of this role for this screen (`None`: the one of a single-screen run, or the
    /// PC's bridge or HMI).
    pub fn child(&self, role: Role, screen: Option<&str>) -> Option<&Child> {
        self.children.iter().find(|c| c.role() == role && c.screen() == screen)
    }

    pub fn is_finished(&self, role: Role, screen: Option<&str>) -> bool {
        self.child(role, screen).is_some_and(Child::is_finished)
    }

    /// Runs killed for making no progress, per child, by name.
    pub fn hangs(&self) -> BTreeMap<String, u32> {
        self.children.iter().map(|c| (c.name(), c.hangs())).collect()
    }

    /// Restarts per child, by name.
    pub fn restarts(&self) -> BTreeMap<String, u32> {
        self.children.iter().map(|c| (c.name(), c.restarts())).collect()
    }

    /// Stops what is still running (SIGTERM, then SIGKILL after 5 s): the alarm processes
    /// first, so that an orderly stop of the estimators and the producers is not journalled as
    /// dead processes; then the others together.
    pub fn stop(&mut self) {
        // Every alarm process first (all at once: a plant PC has one per screen), then the
        // rest together, each group with its own 5 s.
        for alarms_first in [true, false] {
            let group = |c: &&mut Child| (c.role() == Role::Alarm) == alarms_first;
            self.children.iter_mut().filter(group).for_each(Child::terminate);
            let deadline = Instant::now() + Duration::from_secs(5);
            self.children.iter_mut().filter(group).for_each(|c| c.reap_by(deadline));
        }
    }

    /// `{"alarm": pid, "estimator": pid, "producer": pid}` (`null` while one is down; on a
    /// plant PC `alarm.<screen>` …), replaced atomically.
    fn write_pids(&self) {
        let Some(path) = &self.pid_file else { return };
        let map: BTreeMap<String, Option<u32>> = self.children.iter().map(|c| (c.name(), c.pid())).collect();
        if let Ok(text) = serde_json::to_string(&map) {
            let tmp = path.with_extension("tmp");
            if std::fs::write(&tmp, text).is_ok() {
                let _ = std::fs::rename(&tmp, path);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_from_a_quarter_second_to_eight() {
        let ms: Vec<u128> = (0..8).map(|n| restart_backoff(n).as_millis()).collect();
        assert_eq!(ms, [250, 500, 1000, 2000, 4000, 8000, 8000, 8000]);
    }
}
