//! Which alarm transitions the bridge has taken, by their journal sequence number, kept beside
//! the spool: the journal gives back what the wire did not bring (events that came while the
//! bridge was down, or that overflowed its buffer). The alarm process journals every transition
//! before it publishes it, so a transition seen on the wire has all earlier ones on disk.
//!
//! A transition counts as taken once the spool holds it: the caller spools it, then calls
//! [`JournalFollower::taken`]. A bridge killed between the two finds it in the spool (which
//! records each transition's journal seq, passed to [`JournalFollower::open`]), so it is neither
//! lost nor sent twice.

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
    /// `spooled`: the newest journal seq the spool holds for this device.
    pub fn open(journal: Option<PathBuf>, mark_path: PathBuf, spooled: Option<u64>) -> JournalFollower {
        let marked = std::fs::read_to_string(&mark_path)
            .ok()
            .and_then(|s| s.trim().parse::<u64>().ok());
        let last = marked.max(spooled);
        JournalFollower {
            journal,
            mark_path,
            last,
        }
    }

    /// At start: the transitions journalled since the mark, to be spooled and then
    /// [`taken`](Self::taken). A bridge without a mark (its first start) takes none: its birth
    /// carries the alarms' current states.
    pub fn since_mark(&mut self) -> Result<Vec<Transition>, JournalError> {
        let entries = self.read()?;
        match self.last {
            Some(l) => {
                // The mark catches up with what the spool held.
                self.mark(l);
                Ok(entries.into_iter().filter(|t| t.seq > l).collect())
            }
            None => {
                if let Some(newest) = entries.iter().map(|t| t.seq).max() {
                    self.mark(newest);
                }
                Ok(Vec::new())
            }
        }
    }

    /// A transition from the wire: whether it is new, and the journalled ones before it that
    /// the wire skipped (in order). Nothing is marked until [`taken`](Self::taken).
    pub fn take(&self, t: &Transition) -> Result<Option<Vec<Transition>>, JournalError> {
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
        Ok(Some(skipped))
    }

    /// The spool holds every transition up to `seq`.
    pub fn taken(&mut self, seq: u64) {
        if self.last.is_none_or(|l| seq > l) {
            self.mark(seq);
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spool::Spool;
    use springwatch_alarm::journal::Journal;

    fn transition(seq: u64) -> Transition {
        let line = r#"{"seq":0,"kind":"spring","source":"k1y","state":"unacknowledged","previous_state":"normal","priority":"alarm","action":"condition","operator":"","message":"k1y: loss 20.0 %","loss":0.2,"loss_sigma":0.001,"loss_bound":0.197,"first_crossed_s":32.0,"first_crossed_unix_ms":1000,"t_s":34.0,"unix_ms":2000,"active":true,"input_seq":68}"#;
        let mut t: Transition = serde_json::from_str(line).expect("a journal line");
        t.seq = seq;
        t.unix_ms += seq;
        t
    }

    fn spooled_seqs(spool: &Spool) -> Vec<Option<u64>> {
        spool.pending().iter().map(|r| r.journal_seq).collect()
    }

    /// The bridge is killed after it spooled a transition from the wire (and the one the wire
    /// skipped) but before it marked them: the restarted bridge sends each exactly once. Killed
    /// before spooling, it takes them from the journal.
    #[test]
    fn a_kill_between_spooling_and_marking_neither_loses_nor_repeats_a_transition() {
        let dir = std::env::temp_dir().join(format!("springwatch-follow-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let (journal_path, mark, spool_path) = (dir.join("alarms.jsonl"), dir.join("mark"), dir.join("spool.jsonl"));
        let (mut journal, _) = Journal::open(&journal_path).expect("journal");
        for seq in 0..3 {
            journal.append(&transition(seq)).expect("append");
        }
        let mut follower = JournalFollower::open(Some(journal_path.clone()), mark.clone(), None);
        assert!(
            follower.since_mark().expect("read").is_empty(),
            "a first start takes none"
        );
        journal.append(&transition(3)).expect("append");
        journal.append(&transition(4)).expect("append");
        {
            let (mut spool, _) = Spool::open(&spool_path, 1 << 20).expect("spool");
            let skipped = follower.take(&transition(4)).expect("read").expect("new");
            assert_eq!(skipped.iter().map(|t| t.seq).collect::<Vec<_>>(), vec![3]);
            for t in skipped.iter().chain([&transition(4)]) {
                spool.put_transition("s", t.seq, vec![]);
            }
            // Killed here: not marked.
        }
        let (spool, _) = Spool::open(&spool_path, 1 << 20).expect("spool");
        assert_eq!(spooled_seqs(&spool), vec![Some(3), Some(4)]);
        let mut restarted = JournalFollower::open(Some(journal_path.clone()), mark.clone(), spool.journal_seq("s"));
        assert!(
            restarted.since_mark().expect("read").is_empty(),
            "the spool has them: not again"
        );
        assert!(restarted.take(&transition(4)).expect("read").is_none());
        assert_eq!(
            std::fs::read_to_string(&mark).expect("mark").trim(),
            "4",
            "the mark caught up"
        );

        // Killed before spooling seq 5: the journal gives it back.
        journal.append(&transition(5)).expect("append");
        assert!(restarted.take(&transition(5)).expect("read").is_some());
        let mut again = JournalFollower::open(Some(journal_path), mark, spool.journal_seq("s"));
        let missed = again.since_mark().expect("read");
        assert_eq!(missed.iter().map(|t| t.seq).collect::<Vec<_>>(), vec![5]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
