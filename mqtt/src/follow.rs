//! Which alarm transitions the bridge has taken, by their journal sequence number, kept beside
//! the spool: the journal gives back what the wire did not bring (events that came while the
//! bridge was down, or that overflowed its buffer). The alarm process journals every transition
//! before it publishes it, so a transition seen on the wire has all earlier ones on disk.

use std::path::PathBuf;

use springwatch_alarm::Transition;
use springwatch_alarm::journal::{self, JournalError};

pub struct JournalFollower {
    journal: Option<PathBuf>,
    mark_path: PathBuf,
    /// The newest journal seq taken.
    last: Option<u64>,
}

impl JournalFollower {
    pub fn open(journal: Option<PathBuf>, mark_path: PathBuf) -> JournalFollower {
        let last = std::fs::read_to_string(&mark_path)
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok());
        JournalFollower {
            journal,
            mark_path,
            last,
        }
    }

    /// At start: the transitions journalled since the mark. A bridge without a mark (its first
    /// start) takes none: its birth carries the alarms' current states.
    pub fn since_mark(&mut self) -> Result<Vec<Transition>, JournalError> {
        let entries = self.read()?;
        let missed: Vec<Transition> = match self.last {
            Some(l) => entries.into_iter().filter(|t| t.seq > l).collect(),
            None => {
                self.last = entries.iter().map(|t| t.seq).max();
                Vec::new()
            }
        };
        if let Some(t) = missed.last() {
            self.mark(t.seq);
        } else if let Some(l) = self.last {
            self.mark(l);
        }
        Ok(missed)
    }

    /// A transition from the wire: whether it is new, and the journalled ones before it that
    /// the wire skipped (in order).
    pub fn take(&mut self, t: &Transition) -> Result<Option<Vec<Transition>>, JournalError> {
        if self.last.is_some_and(|l| t.seq <= l) {
            return Ok(None);
        }
        let skipped = match self.last {
            Some(l) if t.seq > l + 1 => self
                .read()?
                .into_iter()
                .filter(|j| j.seq > l && j.seq < t.seq)
                .collect(),
            _ => Vec::new(),
        };
        self.mark(t.seq);
        Ok(Some(skipped))
    }

    fn read(&self) -> Result<Vec<Transition>, JournalError> {
        match &self.journal {
            Some(p) if p.exists() => Ok(journal::read(p)?.entries),
            _ => Ok(Vec::new()),
        }
    }

    fn mark(&mut self, seq: u64) {
        self.last = Some(seq);
        if let Err(e) = std::fs::write(&self.mark_path, format!("{seq}\n")) {
            tracing::warn!(path = %self.mark_path.display(), error = %e, "journal mark not written: a restart may send transitions twice");
        }
    }
}
