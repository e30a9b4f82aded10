//! The durable journal: every state change appended as one JSON line and fsynced before the event
//! is published, read back at start-up so that a restarted alarm process resumes the exact
//! states. A damaged tail (the process or the PC died mid-write: a partial line, a complete but
//! corrupt last line, NUL or binary bytes) is detected, reported with its line and byte offset,
//! and cut off exactly at the end of the last good line; it was never fsynced, so it was never
//! published either. CRLF line ends and a UTF-8 byte-order mark are read as the text they are.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Seek, SeekFrom, Write};
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt};
use std::path::{Path, PathBuf};

use crate::core::Transition;

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("journal {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "journal {path}: line {line} (byte {offset}) is not an alarm event ({message}); only the end of the file may be torn"
    )]
    Corrupt {
        path: PathBuf,
        line: usize,
        offset: u64,
        message: String,
    },
}

/// What reading a journal found.
#[derive(Debug, Default)]
pub struct Contents {
    pub entries: Vec<Transition>,
    /// A damaged tail that was dropped: where it starts and how long it is.
    pub torn: Option<TornTail>,
}

/// The damaged end of a journal: from its first bad line to the end of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TornTail {
    /// Line number of its first line (1-based).
    pub line: usize,
    /// Byte offset of the end of the last good line, where the file is cut (blank lines between
    /// it and the first bad line go with the tail).
    pub offset: u64,
    pub bytes: u64,
}

/// The newest transition of each source: the alarms' states as the journal leaves them (what a
/// view or a bridge starting up shows before the first live event). In journal order.
pub fn last_per_source(entries: &[Transition]) -> Vec<&Transition> {
    let mut newest: std::collections::HashMap<&str, usize> = std::collections::HashMap::new();
    for (i, t) in entries.iter().enumerate() {
        newest.insert(&t.source, i);
    }
    let mut last: Vec<usize> = newest.into_values().collect();
    last.sort_unstable();
    last.into_iter().map(|i| &entries[i]).collect()
}

/// Reads a journal without changing it (for listings). A damaged tail is reported, not fatal; a
/// bad line followed by good ones is an error naming its line and byte offset.
pub fn read(path: &Path) -> Result<Contents, JournalError> {
    let io = |source| JournalError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Contents::default()),
        Err(e) => return Err(io(e)),
    };
    // A device or a pipe is not a journal (/dev/zero would be read for ever).
    if !file.metadata().map_err(io)?.is_file() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file",
        )));
    }
    let mut reader = BufReader::new(file);
    let mut out = Contents::default();
    // The first bad line since the last good one: (line, offset, message).
    let mut bad: Option<(usize, u64, String)> = None;
    let mut line = Vec::new();
    let (mut offset, mut n) = (0u64, 0usize);
    // Where the last good line ends: a damaged tail is cut there.
    let mut good_end = 0u64;
    loop {
        line.clear();
        let len = reader.read_until(b'\n', &mut line).map_err(io)?;
        if len == 0 {
            break;
        }
        n += 1;
        let start = offset;
        offset += len as u64;
        let text = record_bytes(&line, start == 0);
        if text.iter().all(|b| b.is_ascii_whitespace()) {
            continue;
        }
        match serde_json::from_slice::<Transition>(text) {
            Ok(t) => {
                if let Some((line, offset, message)) = bad.take() {
                    return Err(JournalError::Corrupt {
                        path: path.to_path_buf(),
                        line,
                        offset,
                        message,
                    });
                }
                out.entries.push(t);
                good_end = offset;
            }
            Err(e) => {
                bad.get_or_insert((n, start, e.to_string()));
            }
        }
    }
    out.torn = bad.map(|(line, _, _)| TornTail {
        line,
        offset: good_end,
        bytes: offset - good_end,
    });
    Ok(out)
}

/// One line's record: without its line end (LF or CRLF) and, on the first line, a UTF-8 BOM.
fn record_bytes(line: &[u8], first: bool) -> &[u8] {
    let mut r = line;
    if first && r.starts_with(&[0xEF, 0xBB, 0xBF]) {
        r = &r[3..];
    }
    if let [rest @ .., b'\n'] = r {
        r = rest;
    }
    if let [rest @ .., b'\r'] = r {
        r = rest;
    }
    r
}

/// An open journal for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
}

/// Copies the journal's bytes from `offset` to the end into `<journal>.tail-<offset>` (owner
/// only, fsynced) and returns its path.
fn keep_tail(path: &Path, offset: u64) -> std::io::Result<PathBuf> {
    let mut name = path.as_os_str().to_owned();
    name.push(format!(".tail-{offset}"));
    let side = PathBuf::from(name);
    let mut from = File::open(path)?;
    from.seek(SeekFrom::Start(offset))?;
    let mut to = OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(true)
        .mode(0o600)
        .open(&side)?;
    std::io::copy(&mut from, &mut to)?;
    to.sync_all()?;
    Ok(side)
}

impl Journal {
    /// Opens (or creates) the journal; returns what it held. A torn last line is cut off with a
    /// warning.
    pub fn open(path: &Path) -> Result<(Journal, Contents), JournalError> {
        let io = |source| JournalError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::DirBuilder::new()
                .recursive(true)
                .mode(0o700)
                .create(dir)
                .map_err(io)?;
        }
        let contents = read(path)?;
        // Owner-only: the plant's alarm history is for the service user (and its operators,
        // who act as that user), not for every account on the edge PC.
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .mode(0o600)
            .open(path)
            .map_err(io)?;
        // A journal made before (or by another tool) is made owner-only as well.
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = file.metadata().map_err(io)?.permissions().mode();
            if mode & 0o077 != 0 {
                file.set_permissions(std::fs::Permissions::from_mode(mode & 0o700))
                    .map_err(io)?;
            }
        }
        if let Some(TornTail { line, offset, bytes }) = contents.torn {
            // Kept beside the journal before the cut: a tail of more than one line is more than
            // a torn append (another build's lines, a damaged disk), and someone may want it.
            let kept = keep_tail(path, offset).map_err(io)?;
            tracing::warn!(
                journal = %path.display(),
                line,
                offset,
                bytes,
                kept = %kept.display(),
                "damaged tail of the alarm journal: cut off at the end of the last good line, kept in the side file"
            );
            file.set_len(offset).map_err(io)?;
            file.seek(SeekFrom::End(0)).map_err(io)?;
            file.sync_all().map_err(io)?;
        }
        // A file that does not end in a newline (torn before the newline of a valid record)
        // gets one, so the next record starts on its own line.
        let len = file.metadata().map_err(io)?.len();
        if len > 0 {
            let mut r = File::open(path).map_err(io)?;
            r.seek(SeekFrom::End(-1)).map_err(io)?;
            let mut last = [0u8; 1];
            std::io::Read::read_exact(&mut r, &mut last).map_err(io)?;
            if last[0] != b'\n' {
                file.write_all(b"\n").map_err(io)?;
                file.sync_data().map_err(io)?;
            }
        }
        Ok((
            Journal {
                file,
                path: path.to_path_buf(),
                buf: Vec::with_capacity(1024),
            },
            contents,
        ))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one event and fsyncs: when this returns, the event survives a crash.
    pub fn append(&mut self, t: &Transition) -> Result<(), JournalError> {
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, t).map_err(|e| JournalError::Io {
            path: self.path.clone(),
            source: std::io::Error::other(e),
        })?;
        self.buf.push(b'\n');
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        let before = self.file.metadata().map_err(io)?.len();
        if let Err(e) = self.file.write_all(&self.buf).and_then(|()| self.file.sync_data()) {
            // A full disk may have taken part of the line: cut back to the last whole one, so
            // that the records appended once the disk allows follow a clean line end.
            let _ = self.file.set_len(before);
            let _ = self.file.seek(SeekFrom::End(0));
            return Err(io(e));
        }
        Ok(())
    }
}
