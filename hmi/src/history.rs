//! The trends' history: the last hour at one point a second, and days at one point a minute,
//! the minutes kept in a file so that a restart of the HMI (or of the PC) keeps them. Time as
//! data; the file is written by the shell, one line per minute (JSON of [`HistoryPoint`]).

use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The fine history, s.
pub const FINE_S: f64 = 3600.0;
/// One fine point per this much wall time at most, ms.
const FINE_STEP_MS: u64 = 1000;
/// One coarse point per minute: the newest point of that minute, ms.
const COARSE_STEP_MS: u64 = 60_000;

/// One point of the trends: each k_iy as a fraction of nominal with its σ, and the load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryPoint {
    pub unix_ms: u64,
    /// k1y..k4y: [value/nominal, σ/nominal], or null before they are known.
    pub springs: [Option<[f64; 2]>; 4],
    pub load: LoadPoint,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LoadPoint {
    pub unix_ms: u64,
    pub value: f64,
    pub sigma: f64,
}

/// The two tiers.
pub struct History {
    fine: VecDeque<HistoryPoint>,
    coarse: VecDeque<HistoryPoint>,
    /// The newest point of the minute in progress (it becomes a coarse point when the minute
    /// ends).
    minute: Option<HistoryPoint>,
    coarse_keep_ms: u64,
}

impl History {
    /// Keeps the minutes for `days`.
    pub fn new(days: f64) -> History {
        History {
            fine: VecDeque::new(),
            coarse: VecDeque::new(),
            minute: None,
            coarse_keep_ms: (days * 86_400_000.0) as u64,
        }
    }

    /// Takes a point if a fine point is due (the newest is a second old); returns whether it
    /// was taken, and the minute it closed, if any, for the file.
    pub fn push(&mut self, p: HistoryPoint) -> (bool, Option<HistoryPoint>) {
        let minute_ended = self
            .minute
            .as_ref()
            .is_some_and(|m| p.unix_ms / COARSE_STEP_MS != m.unix_ms / COARSE_STEP_MS);
        let closed = if minute_ended { self.minute.take() } else { None };
        if let Some(c) = &closed {
            self.add_coarse(c.clone());
        }
        self.minute = Some(p.clone());
        let due = self.fine.back().is_none_or(|f| p.unix_ms >= f.unix_ms + FINE_STEP_MS);
        if due {
            let keep_from = p.unix_ms.saturating_sub((FINE_S * 1000.0) as u64);
            self.fine.push_back(p);
            while self.fine.front().is_some_and(|f| f.unix_ms < keep_from) {
                self.fine.pop_front();
            }
        }
        (due, closed)
    }

    /// A minute read back from the file (oldest first).
    pub fn add_coarse(&mut self, p: HistoryPoint) {
        if self.coarse.back().is_some_and(|c| p.unix_ms <= c.unix_ms) {
            return;
        }
        let keep_from = p.unix_ms.saturating_sub(self.coarse_keep_ms);
        self.coarse.push_back(p);
        while self.coarse.front().is_some_and(|c| c.unix_ms < keep_from) {
            self.coarse.pop_front();
        }
    }

    /// Every point since `since_ms`, oldest first: the minutes before the fine hour begins, then
    /// the fine points.
    pub fn since(&self, since_ms: u64) -> Vec<HistoryPoint> {
        let fine_from = self.fine.front().map_or(u64::MAX, |f| f.unix_ms);
        self.coarse
            .iter()
            .filter(|c| c.unix_ms >= since_ms && c.unix_ms < fine_from)
            .chain(self.fine.iter().filter(|f| f.unix_ms >= since_ms))
            .cloned()
            .collect()
    }

    /// The minutes kept (what the file should hold).
    pub fn minutes(&self) -> impl Iterator<Item = &HistoryPoint> {
        self.coarse.iter()
    }
}

/// Problems with the history file: the HMI runs on without it, and says so.
#[derive(Debug, thiserror::Error)]
pub enum HistoryFileError {
    #[error("history file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// What reading the file found.
#[derive(Debug, Default)]
pub struct Loaded {
    pub points: Vec<HistoryPoint>,
    /// Lines that were not a history point (a torn last line after a power cut, or damage):
    /// skipped, and counted here for the log.
    pub skipped_lines: usize,
}

/// Reads the minutes from the file; a missing file is an empty history.
pub fn load(path: &Path) -> Result<Loaded, HistoryFileError> {
    let io = |source| HistoryFileError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Loaded::default()),
        Err(e) => return Err(io(e)),
    };
    if !file.metadata().map_err(io)?.is_file() {
        return Err(io(std::io::Error::other("not a regular file")));
    }
    let mut loaded = Loaded::default();
    for line in std::io::BufReader::new(file).split(b'\n') {
        let line = line.map_err(io)?;
        match serde_json::from_slice::<HistoryPoint>(&line) {
            Ok(p) if p.springs.iter().flatten().flatten().all(|x| x.is_finite()) => loaded.points.push(p),
            _ if line.iter().all(|b| b.is_ascii_whitespace()) => {}
            _ => loaded.skipped_lines += 1,
        }
    }
    Ok(loaded)
}

/// The file, appended to once a minute. At start it is rewritten with only the minutes kept,
/// so it never grows past the kept days.
pub struct HistoryFile {
    path: PathBuf,
    file: std::fs::File,
}

impl HistoryFile {
    /// Rewrites the file with `minutes` (through a temporary file and a rename: a crash leaves
    /// the old file or the new one), then opens it for appending.
    pub fn rewrite<'a>(
        path: &Path,
        minutes: impl Iterator<Item = &'a HistoryPoint>,
    ) -> Result<HistoryFile, HistoryFileError> {
        let io = |source| HistoryFileError::Io {
            path: path.to_path_buf(),
            source,
        };
        let tmp = path.with_extension("tmp");
        {
            let mut w = std::io::BufWriter::new(std::fs::File::create(&tmp).map_err(io)?);
            for m in minutes {
                let line = serde_json::to_string(m).map_err(|e| io(e.into()))?;
                writeln!(w, "{line}").map_err(io)?;
            }
            w.into_inner().map_err(|e| io(e.into_error()))?.sync_all().map_err(io)?;
        }
        std::fs::rename(&tmp, path).map_err(io)?;
        let file = std::fs::OpenOptions::new().append(true).open(path).map_err(io)?;
        Ok(HistoryFile {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one minute (one whole line per write: a crash tears at most the last line, which
    /// the next start skips).
    pub fn append(&mut self, p: &HistoryPoint) -> Result<(), HistoryFileError> {
        let mut line = serde_json::to_string(p).map_err(|e| self.io(e.into()))?;
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(|e| self.io(e))
    }

    fn io(&self, source: std::io::Error) -> HistoryFileError {
        HistoryFileError::Io {
            path: self.path.clone(),
            source,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(unix_ms: u64, k1y: f64) -> HistoryPoint {
        HistoryPoint {
            unix_ms,
            springs: [Some([k1y, 0.01]), Some([1.0, 0.01]), None, Some([1.0, 0.01])],
            load: LoadPoint {
                unix_ms,
                value: 100.0,
                sigma: 20.0,
            },
        }
    }

    const T0: u64 = 1_800_000_000_000;

    /// Three hours at two estimates a second: the last hour a point a second, the two before a
    /// point a minute, each the newest of its minute.
    #[test]
    fn beyond_the_hour_a_point_a_minute_is_kept() {
        let mut h = History::new(7.0);
        let mut closed = Vec::new();
        for i in 0..(3 * 3600 * 2) {
            let t = T0 + 500 * i;
            let (_, c) = h.push(point(t, 1.0 - i as f64 * 1e-6));
            closed.extend(c);
        }
        let end = T0 + 500 * (3 * 3600 * 2 - 1);
        let all = h.since(0);
        // The fine hour is cut when a fine point is taken (a second apart): it may reach back
        // half a second further than an hour before the newest point.
        let fine_from = end - 3_600_500;
        let fine: Vec<_> = all.iter().filter(|p| p.unix_ms >= fine_from).collect();
        let coarse: Vec<_> = all.iter().filter(|p| p.unix_ms < fine_from).collect();
        assert!((3599..=3601).contains(&fine.len()), "{} fine points", fine.len());
        assert!((119..=121).contains(&coarse.len()), "{} coarse points", coarse.len());
        assert!(all.windows(2).all(|w| w[0].unix_ms < w[1].unix_ms), "in time order");
        // Each minute's point is its newest: 500 ms before the next minute begins.
        for c in &coarse {
            assert_eq!(c.unix_ms % 60_000, 59_500, "{}", c.unix_ms);
        }
        // What went to the file is every closed minute.
        assert_eq!(closed.len(), h.minutes().count());
        assert_eq!(h.since(end - 1000).len(), 1, "a fine point a second");
    }

    #[test]
    fn minutes_older_than_the_kept_days_go() {
        let mut h = History::new(1.0);
        for m in 0..(3 * 1440) {
            h.add_coarse(point(T0 + 60_000 * m, 1.0));
        }
        let kept: Vec<_> = h.minutes().collect();
        assert_eq!(kept.len(), 1441);
        // Out of order (a clock set back): not taken.
        h.add_coarse(point(T0, 1.0));
        assert_eq!(h.minutes().count(), 1441);
    }

    /// The file survives a restart; a torn last line (a power cut mid-write) and a damaged line
    /// are skipped and counted, never fatal.
    #[test]
    fn the_file_is_read_back_and_a_torn_line_is_skipped() {
        let dir = std::env::temp_dir().join(format!("springwatch-hmi-history-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("h.jsonl");
        let minutes: Vec<_> = (0..5).map(|m| point(T0 + 60_000 * m, 0.9)).collect();
        let mut f = HistoryFile::rewrite(&path, minutes.iter()).expect("rewrite");
        f.append(&point(T0 + 60_000 * 5, 0.8)).expect("append");
        drop(f);
        let mut bytes = std::fs::read(&path).expect("read");
        bytes.extend_from_slice(b"{\"unix_ms\":1800000360000,\"spr");
        std::fs::write(&path, &bytes).expect("tear");
        let loaded = load(&path).expect("load");
        assert_eq!(loaded.points.len(), 6);
        assert_eq!(loaded.skipped_lines, 1);
        assert_eq!(loaded.points[5].springs[0], Some([0.8, 0.01]));
        // Rewriting keeps what was good and drops the torn line.
        let mut h = History::new(7.0);
        for p in loaded.points {
            h.add_coarse(p);
        }
        drop(HistoryFile::rewrite(&path, h.minutes()).expect("rewrite"));
        let again = load(&path).expect("load");
        assert_eq!((again.points.len(), again.skipped_lines), (6, 0));
        assert!(load(&dir.join("missing.jsonl")).expect("missing").points.is_empty());
        assert!(load(Path::new("/dev/null")).is_err(), "not a regular file");
        std::fs::remove_dir_all(&dir).ok();
    }
}
