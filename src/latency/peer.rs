//! The two sides' process handling: the parent's handle on its `bench-peer` child (its stdout
//! lines, its stderr kept for error messages, its exit), and the child's watchdog.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use crossbeam::channel::{self, RecvTimeoutError};

use super::transports::TransportKind;

/// Where the parent reads the peer's stdout lines.
pub trait PeerLink {
    /// The next stdout line of the peer that `accept` takes.
    fn line(&mut self, what: &str, timeout: Duration, accept: &dyn Fn(&str) -> bool) -> anyhow::Result<String>;
}

/// The child process running `bench-peer`.
pub struct Peer {
    child: Child,
    stdout: channel::Receiver<String>,
    stderr: Arc<Mutex<Vec<String>>>,
    reaped: bool,
}

impl Peer {
    pub fn spawn(exe: &std::path::Path, argv: &[String], kind: TransportKind) -> anyhow::Result<Peer> {
        let mut child = Command::new(exe)
            .args(argv)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("spawning {} {}", exe.display(), argv.join(" ")))?;
        let (tx, rx) = channel::unbounded();
        let stderr = Arc::new(Mutex::new(Vec::new()));
        if let Some(out) = child.stdout.take() {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        if let Some(err) = child.stderr.take() {
            let keep = Arc::clone(&stderr);
            let name = kind.name();
            std::thread::spawn(move || {
                for line in BufReader::new(err).lines() {
                    let Ok(line) = line else { break };
                    tracing::debug!(transport = name, "bench-peer: {line}");
                    if let Ok(mut v) = keep.lock() {
                        if v.len() >= 40 {
                            v.remove(0);
                        }
                        v.push(line);
                    }
                }
            });
        }
        Ok(Peer {
            child,
            stdout: rx,
            stderr,
            reaped: false,
        })
    }

    pub fn stderr_tail(&self) -> String {
        match self.stderr.lock() {
            Ok(v) if !v.is_empty() => format!("; its stderr:\n{}", v.join("\n")),
            _ => String::new(),
        }
    }

    pub fn kill(&mut self) -> anyhow::Result<ExitStatus> {
        let _ = self.child.kill();
        self.reaped = true;
        let status = self.child.wait().context("waiting for bench-peer")?;
        std::thread::sleep(Duration::from_millis(20));
        Ok(status)
    }

    /// Waits for the exit (killing it after `timeout`).
    pub fn finish(&mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().context("waiting for bench-peer")? {
                self.reaped = true;
                // Let the stderr reader take the last lines.
                std::thread::sleep(Duration::from_millis(20));
                return Ok(status);
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                let status = self.child.wait();
                self.reaped = true;
                bail!("bench-peer did not exit within {timeout:?} and was killed ({status:?})");
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl PeerLink for Peer {
    fn line(&mut self, what: &str, timeout: Duration, accept: &dyn Fn(&str) -> bool) -> anyhow::Result<String> {
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.stdout.recv_timeout(left) {
                Ok(l) if accept(&l) => return Ok(l),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => bail!("no {what} within {timeout:?}"),
                Err(RecvTimeoutError::Disconnected) => {
                    // Its stdout closed: it is exiting (give it a moment to be reaped).
                    let mut status = None;
                    for _ in 0..100 {
                        status = self.child.try_wait().ok().flatten();
                        if status.is_some() {
                            break;
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    let status = status.map_or_else(|| "still running".to_string(), |s| s.to_string());
                    bail!("bench-peer ended before its {what} ({status})");
                }
            }
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if !self.reaped {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The child's hard limits: a deadline and its parent's liveness.
pub struct Watchdog {
    deadline: Instant,
    limit_s: f64,
    ppid: libc::pid_t,
}

impl Watchdog {
    pub fn new(limit_s: f64) -> Watchdog {
        let limit = Duration::try_from_secs_f64(limit_s).unwrap_or(Duration::from_secs(3600));
        Watchdog {
            deadline: Instant::now() + limit,
            limit_s,
            ppid: parent_pid(),
        }
    }

    pub fn check(&self) -> anyhow::Result<()> {
        if Instant::now() > self.deadline {
            bail!("bench-peer: gave up after {:.1} s", self.limit_s);
        }
        if parent_pid() != self.ppid {
            bail!("bench-peer: the parent process is gone");
        }
        Ok(())
    }
}

fn parent_pid() -> libc::pid_t {
    // SAFETY: getppid has no preconditions and cannot fail.
    unsafe { libc::getppid() }
}
