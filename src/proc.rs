//! What every springwatch process does the same way: logging through tracing, and SIGINT /
//! SIGTERM turned into a shutdown flag.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// What every process does first: files and directories it creates are its owner's only
/// (umask 077: journals, baselines, recordings, summaries and logs hold plant data, and
/// nothing in them is for other users), and logging starts.
pub fn init(default_filter: &str) {
    // SAFETY: umask(2) has no preconditions and cannot fail.
    unsafe {
        libc::umask(0o077);
    }
    // A file-size limit (or a full quota) must be an error the process handles (the alarm's
    // `journal` health alarm), not SIGXFSZ killing it.
    // SAFETY: setting a signal's disposition to SIG_IGN has no preconditions.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    init_tracing(default_filter);
}

/// Logs to stderr; `RUST_LOG` overrides `default_filter`. iceoryx2's own filter is set to warn.
fn init_tracing(default_filter: &str) {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

/// A flag set by the first SIGINT or SIGTERM (a second one of either terminates at once).
pub fn shutdown_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered before the flag: while the flag is already set, a second signal exits.
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&flag))?;
        signal_hook::flag::register(sig, Arc::clone(&flag))?;
    }
    Ok(flag)
}
