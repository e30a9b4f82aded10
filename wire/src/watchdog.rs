//! The service manager's watchdog (systemd's `WatchdogSec=`, or `springwatch run`, which speaks
//! the same protocol): a process tells it that it is ready and, from its main loop, that it is
//! still making progress. A process that stops pinging (a hang, a busy loop, SIGSTOP) is killed
//! and restarted by the manager. Without `NOTIFY_SOCKET` every call does nothing.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

/// Pings sent per watchdog timeout: one late or lost ping is not a hang.
const PINGS_PER_TIMEOUT: u32 = 4;

/// The watchdog of this process, from the environment (`WATCHDOG_USEC`, and `WATCHDOG_PID` if
/// set, as sd_watchdog_enabled(3) reads them).
#[derive(Debug)]
pub struct Watchdog {
    /// How often to ping; `None`: no watchdog asked for.
    every: Option<Duration>,
    last: Instant,
}

impl Watchdog {
    pub fn from_env() -> Watchdog {
        let usec = std::env::var("WATCHDOG_USEC").ok().and_then(|s| s.parse::<u64>().ok());
        let for_me = std::env::var("WATCHDOG_PID")
            .ok()
            .and_then(|s| s.parse::<u32>().ok())
            .is_none_or(|pid| pid == std::process::id());
        let every = usec
            .filter(|&u| u > 0 && for_me)
            .map(|u| Duration::from_micros(u) / PINGS_PER_TIMEOUT);
        Watchdog {
            every,
            last: Instant::now(),
        }
    }

    /// Start-up is done: the manager starts counting pings from here.
    pub fn ready(&mut self) {
        let _ = sd_notify::notify(false, &[NotifyState::Ready]);
        self.last = Instant::now();
    }

    /// Call from the main loop on every turn; sends a ping when one is due (it allocates only
    /// then, a few times per timeout).
    pub fn ping(&mut self) {
        let Some(every) = self.every else { return };
        if self.last.elapsed() >= every {
            let _ = sd_notify::notify(false, &[NotifyState::Watchdog]);
            self.last = Instant::now();
        }
    }

    /// An orderly stop has begun (no more pings will come).
    pub fn stopping(&self) {
        let _ = sd_notify::notify(false, &[NotifyState::Stopping]);
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::net::UnixDatagram;

    use super::*;

    /// One test owns the environment of this test binary (the variables are process-wide).
    #[test]
    fn pings_reach_the_notify_socket_at_a_quarter_of_the_timeout() {
        let dir = std::env::temp_dir().join(format!("sw-watchdog-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("notify.sock");
        let socket = UnixDatagram::bind(&path).expect("bind");
        socket.set_nonblocking(true).expect("nonblocking");
        // SAFETY: no other thread of this test binary reads or writes the environment.
        unsafe {
            std::env::set_var("NOTIFY_SOCKET", &path);
            std::env::set_var("WATCHDOG_USEC", "200000");
            std::env::remove_var("WATCHDOG_PID");
        }
        let mut dog = Watchdog::from_env();
        assert_eq!(dog.every, Some(Duration::from_millis(50)));
        dog.ready();
        let start = Instant::now();
        while start.elapsed() < Duration::from_millis(180) {
            dog.ping();
            std::thread::sleep(Duration::from_millis(5));
        }
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while let Ok(n) = socket.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).trim().to_string());
        }
        assert_eq!(got.first().map(String::as_str), Some("READY=1"), "{got:?}");
        let pings = got.iter().filter(|m| *m == "WATCHDOG=1").count();
        assert!((2..=4).contains(&pings), "{got:?}");
        // Another process's watchdog is not this one's.
        // SAFETY: as above.
        unsafe { std::env::set_var("WATCHDOG_PID", "1") };
        assert_eq!(Watchdog::from_env().every, None);
        unsafe {
            std::env::remove_var("NOTIFY_SOCKET");
            std::env::remove_var("WATCHDOG_USEC");
            std::env::remove_var("WATCHDOG_PID");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
