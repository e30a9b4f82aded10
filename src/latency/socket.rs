//! Unix domain stream socket and TCP over 127.0.0.1 (TCP_NODELAY): the child binds and spins on
//! non-blocking reads; the parent connects and writes whole messages at the paced rate.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::Duration;

use anyhow::{Context, anyhow};
use springwatch_wire::clock::monotonic_ns;

use super::pacing::paced;
use super::peer::Watchdog;
use super::protocol::{END_MARK, Recorder, read_header, write_message};
use super::transports::RunOptions;

/// The child's side over a Unix socket at `path`: binds, says `ready <path>`, receives.
pub fn receive_uds(
    path: &str,
    payload: usize,
    wd: &Watchdog,
    rec: &mut Recorder,
    ready: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let _ = std::fs::remove_file(path);
    let listener = UnixListener::bind(path).with_context(|| format!("binding the Unix socket {path}"))?;
    listener.set_nonblocking(true)?;
    ready(&format!("ready {path}"))?;
    let mut stream = accept(wd, || listener.accept().map(|(s, _)| s))?;
    let _ = std::fs::remove_file(path);
    stream.set_nonblocking(true)?;
    stream_receive(&mut stream, payload, wd, rec)
}

/// The child's side over TCP on 127.0.0.1:`port` (0: any free port): binds, says
/// `ready <address>`, receives.
pub fn receive_tcp(
    port: u16,
    payload: usize,
    wd: &Watchdog,
    rec: &mut Recorder,
    ready: &mut dyn FnMut(&str) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let listener = TcpListener::bind(("127.0.0.1", port)).context("binding the TCP socket")?;
    listener.set_nonblocking(true)?;
    ready(&format!("ready {}", listener.local_addr()?))?;
    let mut stream = accept(wd, || listener.accept().map(|(s, _)| s))?;
    stream.set_nonblocking(true)?;
    stream.set_nodelay(true)?;
    stream_receive(&mut stream, payload, wd, rec)
}

/// The parent's side over the Unix socket the child said it is ready on; returns messages sent.
pub fn send_uds(address: &str, payload: usize, opt: &RunOptions) -> anyhow::Result<u64> {
    let mut s = UnixStream::connect(address).with_context(|| format!("connecting to {address}"))?;
    stream_send(&mut s, payload, opt)
}

/// The parent's side over the TCP address the child said it is ready on; returns messages sent.
pub fn send_tcp(address: &str, payload: usize, opt: &RunOptions) -> anyhow::Result<u64> {
    let addr: SocketAddr = address
        .parse()
        .with_context(|| format!("bad TCP address `{address}`"))?;
    let mut s = TcpStream::connect(addr).with_context(|| format!("connecting to {addr}"))?;
    s.set_nodelay(true)?;
    stream_send(&mut s, payload, opt)
}

fn accept<S>(wd: &Watchdog, mut try_accept: impl FnMut() -> std::io::Result<S>) -> anyhow::Result<S> {
    loop {
        match try_accept() {
            Ok(s) => return Ok(s),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                wd.check()?;
                std::thread::sleep(Duration::from_micros(200));
            }
            Err(e) => return Err(anyhow!(e).context("accepting the sender's connection")),
        }
    }
}

/// Reads whole messages, spinning on a non-blocking socket (lower latency than a blocking read,
/// which adds a kernel wake-up); the receive time is taken when a message's last byte is read.
fn stream_receive<S: Read>(s: &mut S, payload: usize, wd: &Watchdog, rec: &mut Recorder) -> anyhow::Result<()> {
    let mut buf = vec![0u8; payload];
    let mut filled = 0usize;
    let mut idle = 0u32;
    loop {
        match s.read(&mut buf[filled..]) {
            Ok(0) => return Ok(()),
            Ok(n) => {
                filled += n;
                if filled == payload {
                    let now = monotonic_ns();
                    filled = 0;
                    let (seq, send_ns) = read_header(&buf);
                    if rec.on_message(seq, send_ns, now) {
                        return Ok(());
                    }
                }
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                idle = idle.wrapping_add(1);
                if idle.is_multiple_of(4096) {
                    wd.check()?;
                }
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(anyhow!(e).context("reading from the socket")),
        }
    }
}

fn stream_send<W: Write>(w: &mut W, payload: usize, opt: &RunOptions) -> anyhow::Result<u64> {
    let mut buf = vec![0u8; payload];
    let sent = paced(opt, |seq| {
        write_message(&mut buf, seq, monotonic_ns);
        w.write_all(&buf).context("writing to the socket")
    })?;
    write_message(&mut buf, sent, || END_MARK);
    w.write_all(&buf).context("writing the terminator")?;
    w.flush()?;
    Ok(sent)
}
