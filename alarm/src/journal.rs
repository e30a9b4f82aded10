//! The durable journal: every state change appended as one JSON line and fsynced before the event
//! is published, read back at start-up so that a restarted alarm process resumes the exact
//! states. A torn last line (the process or the PC died mid-write) is detected, reported and cut
//! off; it was never fsynced, so it was never published either.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Seek, SeekFrom, Write};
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
    #[error("journal {path}: line {line} is not an alarm event ({message}); only the last line may be torn")]
    Corrupt {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// What reading a journal found.
#[derive(Debug, Default)]
pub struct Contents {
    pub entries: Vec<Transition>,
    /// A torn last line that was dropped: its line number and bytes.
    pub torn: Option<(usize, usize)>,
}

/// Reads a journal without changing it (for listings). A torn last line is reported, not fatal.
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
    let mut out = Contents::default();
    let mut lines = BufReader::new(file).lines().enumerate().peekable();
    while let Some((n, line)) = lines.next() {
        let line = line.map_err(io)?;
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Transition>(&line) {
            Ok(t) => out.entries.push(t),
            Err(e) => {
                let last = lines.peek().is_none();
                if last {
                    out.torn = Some((n + 1, line.len()));
                } else {
                    return Err(JournalError::Corrupt {
                        path: path.to_path_buf(),
                        line: n + 1,
                        message: e.to_string(),
                    });
                }
            }
        }
    }
    Ok(out)
}

/// An open journal for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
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
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let contents = read(path)?;
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if let Some((line, bytes)) = contents.torn {
            tracing::warn!(journal = %path.display(), line, bytes, "torn last line in the alarm journal: skipped");
            let len = file.metadata().map_err(io)?.len();
            // Cut the file back to the end of the last complete line.
            let keep = len.saturating_sub(bytes as u64);
            file.set_len(keep).map_err(io)?;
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
        self.file.write_all(&self.buf).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        Ok(())
    }
}
