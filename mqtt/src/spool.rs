//! What waits for the broker, on disk: every alarm transition until the broker has
//! acknowledged it, and the estimates of an outage. One JSON line per record put or done; an
//! alarm's line is synced before it is published, so neither an outage nor the bridge's own
//! restart loses a transition that reached the disk. Bounded: past `max_bytes` the oldest
//! estimates go first, alarm transitions never.

use std::collections::{HashMap, VecDeque};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use crate::session::Sample;

/// One data message waiting.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Record {
    pub id: u64,
    /// The device (screen) it is of; empty in records spooled before a node had several: its
    /// one device.
    #[serde(default)]
    pub device: String,
    /// An alarm transition (never dropped).
    pub alarm: bool,
    pub samples: Vec<Sample>,
    /// The alarm journal's sequence number of the transition it carries: on a restart the
    /// bridge takes from the journal only what is newer than the spool already holds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub journal_seq: Option<u64>,
}

#[derive(serde::Serialize, serde::Deserialize)]
enum Line {
    Put(Record),
    Done(u64),
}

#[derive(Debug, thiserror::Error)]
pub enum SpoolError {
    #[error("spool {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("spool {path} line {line}: not a spool record ({detail}); move the file aside to start afresh")]
    Malformed { path: PathBuf, line: usize, detail: String },
}

/// What opening found.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Restored {
    pub pending: usize,
    /// A last line cut short (a crash while writing it): ignored.
    pub torn_tail: bool,
}

pub struct Spool {
    path: PathBuf,
    file: File,
    pending: VecDeque<Record>,
    /// Serialized size of the pending records, bytes.
    bytes: usize,
    max_bytes: usize,
    next_id: u64,
    /// Per device, the newest journal seq a record put in this file carried.
    journal_seqs: HashMap<String, u64>,
    lines: usize,
    dropped_estimates: u64,
    /// Writes that failed (the records stay in memory and are still sent).
    write_failures: u64,
}

impl Spool {
    pub fn open(path: &Path, max_bytes: usize) -> Result<(Spool, Restored), SpoolError> {
        let io = |source| SpoolError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut pending: VecDeque<Record> = VecDeque::new();
        let mut restored = Restored::default();
        let mut lines = 0;
        let mut next_id = 1;
        let mut journal_seqs: HashMap<String, u64> = HashMap::new();
        if let Ok(f) = File::open(path) {
            let all: Vec<String> = BufReader::new(f).lines().collect::<Result<_, _>>().map_err(io)?;
            for (n, text) in all.iter().enumerate() {
                match serde_json::from_str::<Line>(text) {
                    Ok(Line::Put(r)) => {
                        next_id = next_id.max(r.id + 1);
                        if let Some(seq) = r.journal_seq {
                            note_journal_seq(&mut journal_seqs, &r.device, seq);
                        }
                        pending.push_back(r);
                    }
                    Ok(Line::Done(id)) => pending.retain(|r| r.id != id),
                    Err(_) if n + 1 == all.len() => restored.torn_tail = true,
                    Err(e) => {
                        return Err(SpoolError::Malformed {
                            path: path.to_path_buf(),
                            line: n + 1,
                            detail: e.to_string(),
                        });
                    }
                }
                lines += 1;
            }
        }
        restored.pending = pending.len();
        let file = OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
        let bytes = pending.iter().map(record_bytes).sum();
        let mut spool = Spool {
            path: path.to_path_buf(),
            file,
            pending,
            bytes,
            max_bytes,
            next_id,
            journal_seqs,
            lines,
            dropped_estimates: 0,
            write_failures: 0,
        };
        // A torn tail is rewritten away, so the next line does not join it.
        if restored.torn_tail {
            spool.compact()?;
        }
        Ok((spool, restored))
    }

    /// Keeps a record; an alarm's is synced to disk before this returns.
    pub fn put(&mut self, device: &str, alarm: bool, samples: Vec<Sample>) -> u64 {
        self.put_record(device, alarm, None, samples)
    }

    /// Keeps an alarm transition, with its journal seq, synced to disk before this returns.
    pub fn put_transition(&mut self, device: &str, journal_seq: u64, samples: Vec<Sample>) -> u64 {
        note_journal_seq(&mut self.journal_seqs, device, journal_seq);
        self.put_record(device, true, Some(journal_seq), samples)
    }

    /// The newest journal seq of `device` that a record read from the file at opening, or put
    /// since, carried.
    pub fn journal_seq(&self, device: &str) -> Option<u64> {
        self.journal_seqs.get(device).copied()
    }

    fn put_record(&mut self, device: &str, alarm: bool, journal_seq: Option<u64>, samples: Vec<Sample>) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        let record = Record {
            id,
            device: device.to_string(),
            alarm,
            samples,
            journal_seq,
        };
        self.write(&Line::Put(record.clone()), alarm);
        self.bytes += record_bytes(&record);
        self.pending.push_back(record);
        self.enforce_bound();
        id
    }

    /// The broker has it.
    pub fn done(&mut self, id: u64) {
        let Some(i) = self.pending.iter().position(|r| r.id == id) else {
            return;
        };
        if let Some(r) = self.pending.remove(i) {
            self.bytes = self.bytes.saturating_sub(record_bytes(&r));
        }
        self.write(&Line::Done(id), false);
        if self.lines > 10_000
            && self.lines > 4 * self.pending.len()
            && let Err(e) = self.compact()
        {
            tracing::warn!(error = %e, "spool compaction failed: the file keeps growing until it works");
        }
    }

    /// The id the next record gets.
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    pub fn pending(&self) -> &VecDeque<Record> {
        &self.pending
    }

    pub fn dropped_estimates(&self) -> u64 {
        self.dropped_estimates
    }

    pub fn write_failures(&self) -> u64 {
        self.write_failures
    }

    /// Oldest estimates out until the pending records fit `max_bytes` (alarms stay, even past
    /// it: a transition is never dropped).
    fn enforce_bound(&mut self) {
        while self.bytes > self.max_bytes {
            let Some(i) = self.pending.iter().position(|r| !r.alarm) else {
                return;
            };
            let id = self.pending[i].id;
            self.done(id);
            self.dropped_estimates += 1;
        }
    }

    fn write(&mut self, line: &Line, sync: bool) {
        let mut text = match serde_json::to_string(line) {
            Ok(t) => t,
            Err(e) => {
                tracing::error!(error = %e, "spool record not serializable");
                self.write_failures += 1;
                return;
            }
        };
        text.push('\n');
        let result = self
            .file
            .write_all(text.as_bytes())
            .and_then(|()| if sync { self.file.sync_data() } else { Ok(()) });
        self.lines += 1;
        if let Err(e) = result {
            self.write_failures += 1;
            // Logged at 1, 2, 4, … failures: a full disk cannot flood the log.
            if self.write_failures.is_power_of_two() {
                tracing::error!(path = %self.path.display(), error = %e, failures = self.write_failures,
                    "spool not written (full disk?): kept in memory, lost if the bridge restarts");
            }
        }
    }

    /// Rewrites the file with the pending records only (temp file, sync, rename).
    fn compact(&mut self) -> Result<(), SpoolError> {
        let io = |source| SpoolError::Io {
            path: self.path.clone(),
            source,
        };
        let tmp = self.path.with_extension("compact");
        {
            let mut f = File::create(&tmp).map_err(io)?;
            for r in &self.pending {
                let mut text = serde_json::to_string(&Line::Put(r.clone())).map_err(|e| io(e.into()))?;
                text.push('\n');
                f.write_all(text.as_bytes()).map_err(io)?;
            }
            f.sync_all().map_err(io)?;
        }
        std::fs::rename(&tmp, &self.path).map_err(io)?;
        self.file = OpenOptions::new().append(true).open(&self.path).map_err(io)?;
        self.lines = self.pending.len();
        Ok(())
    }
}

/// Keeps the newest journal seq per device.
fn note_journal_seq(newest: &mut HashMap<String, u64>, device: &str, seq: u64) {
    let n = newest.entry(device.to_string()).or_insert(seq);
    *n = (*n).max(seq);
}

fn record_bytes(r: &Record) -> usize {
    64 + r
        .samples
        .iter()
        .map(|s| {
            s.name.len()
                + 48
                + if let crate::metrics::Value::Text(t) = &s.value {
                    t.len()
                } else {
                    0
                }
        })
        .sum::<usize>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::Value;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("springwatch-spool-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn samples(n: usize) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample {
                name: format!("Springs/k1y/M{i}"),
                unix_ms: i as u64,
                value: Value::Double(i as f64),
            })
            .collect()
    }

    #[test]
    fn pending_records_survive_a_restart_in_order_and_a_torn_tail_is_ignored() {
        let d = dir("restart");
        let path = d.join("spool.jsonl");
        {
            let (mut s, r) = Spool::open(&path, 1 << 20).expect("open");
            assert_eq!(r.pending, 0);
            let a = s.put("s", true, samples(1));
            let b = s.put("s", false, samples(2));
            let _c = s.put("s", true, samples(3));
            s.done(b);
            assert_eq!(s.pending().len(), 2);
            let _ = a;
        }
        // A crash mid-line.
        let mut f = OpenOptions::new().append(true).open(&path).expect("append");
        f.write_all(b"{\"Put\":{\"id\":9,\"al").expect("write");
        drop(f);
        let (mut s, r) = Spool::open(&path, 1 << 20).expect("reopen");
        assert_eq!(
            r,
            Restored {
                pending: 2,
                torn_tail: true
            }
        );
        let ids: Vec<u64> = s.pending().iter().map(|r| r.id).collect();
        assert_eq!(ids, vec![1, 3]);
        assert_eq!(s.put("s", false, samples(1)), 4, "ids go on after the restored ones");
        drop(s);
        assert_eq!(Spool::open(&path, 1 << 20).expect("again").1.pending, 3);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn the_bound_drops_the_oldest_estimates_and_never_an_alarm() {
        let d = dir("bound");
        let (mut s, _) = Spool::open(&d.join("spool.jsonl"), 2_000).expect("open");
        let first_alarm = s.put("s", true, samples(4));
        for _ in 0..50 {
            s.put("s", false, samples(4));
        }
        let last_alarm = s.put("s", true, samples(4));
        assert!(s.dropped_estimates() > 0);
        let kept: Vec<&Record> = s.pending().iter().collect();
        assert!(kept.iter().any(|r| r.id == first_alarm) && kept.iter().any(|r| r.id == last_alarm));
        let estimates: Vec<u64> = kept.iter().filter(|r| !r.alarm).map(|r| r.id).collect();
        assert!(estimates.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(
            estimates.last().copied(),
            Some(last_alarm - 1),
            "the newest estimates kept"
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_malformed_line_inside_the_file_is_an_error_naming_it() {
        let d = dir("malformed");
        std::fs::create_dir_all(&d).expect("dir");
        let path = d.join("spool.jsonl");
        std::fs::write(&path, "garbage\n{\"Done\":1}\n").expect("write");
        let e = Spool::open(&path, 1000).err().expect("refused");
        assert!(e.to_string().contains("line 1"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
