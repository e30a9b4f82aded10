//! Properties: a noisy estimate hovering at a limit does not chatter, and no alarm is raised
//! twice across a restart from the journal.

use proptest::prelude::*;
use springwatch_alarm::core::Command;
use springwatch_alarm::journal::Journal;
use springwatch_alarm::{AlarmConfig, AlarmCore, Now, Transition};
use springwatch_model::ScreenParams;
use springwatch_wire::alarm::OperatorAction;
use springwatch_wire::estimate::{ParamEstimate, StiffnessEstimate, param_flags, phase};

fn estimate(t: f64, loss_k1y: f64, sigma: f64, ph: u32) -> StiffnessEstimate {
    let mut e = StiffnessEstimate::zeroed();
    e.t_s = t;
    e.phase = ph;
    e.n_groups = 1;
    e.group_members[0] = 1 << 1;
    e.groups[0] = ParamEstimate {
        value: 1.0e6 * (1.0 - loss_k1y),
        sigma: 1.0e6 * sigma,
        nominal: 1.0e6,
        flags: param_flags::IDENTIFIABLE,
        ..Default::default()
    };
    e.mass_kg.value = 18900.0;
    e
}

fn now(t: f64) -> Now {
    Now {
        stream_s: t,
        unix_ms: 1_800_000_000_000 + (t * 1000.0) as u64,
        mono_s: t,
    }
}

fn raises(ts: &[Transition]) -> usize {
    ts.iter()
        .filter(|t| t.source == "k1y" && t.action == "condition" && t.state == "unacknowledged")
        .count()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Noise of up to ±3 points around the warning limit (bound = loss − 2σ): at most one raise
    /// per on-delay + off-delay period.
    #[test]
    fn a_noisy_estimate_at_a_limit_does_not_chatter(
        noise in proptest::collection::vec(-0.03f64..0.03, 200..600),
        sigma in 0.0f64..0.01,
    ) {
        let cfg = AlarmConfig::default();
        let mut c = AlarmCore::new(&ScreenParams::slk3661w(), cfg);
        let mut all = Vec::new();
        let dt = 0.5;
        for (k, n) in noise.iter().enumerate() {
            let t = k as f64 * dt;
            // Hover so that the bound sits at the 10 % limit.
            let loss = cfg.warning_loss + 2.0 * sigma + n;
            c.on_estimate(&estimate(t, loss, sigma, phase::STEADY), now(t));
            all.extend(c.take_transitions());
        }
        let duration = noise.len() as f64 * dt;
        let period = cfg.on_delay_s + cfg.off_delay_s;
        let allowed = (duration / period).ceil() as usize + 1;
        prop_assert!(raises(&all) <= allowed, "{} raises in {duration} s (allowed {allowed})", raises(&all));
    }

    /// A run restarted from its journal at any point raises nothing that was already raised:
    /// raise and return-to-normal events of a source alternate across the restart.
    #[test]
    fn no_event_is_raised_twice_across_a_restart(
        losses in proptest::collection::vec(0.0f64..0.45, 40..160),
        phases in proptest::collection::vec(0u8..10, 40..160),
        acks in proptest::collection::vec(any::<bool>(), 40..160),
        cut in 1usize..39,
    ) {
        let dir = std::env::temp_dir().join(format!("sw-alarm-prop-{}-{cut}-{}", std::process::id(), losses.len()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("alarms.jsonl");
        let screen = ScreenParams::slk3661w();
        let cfg = AlarmConfig { on_delay_s: 1.0, off_delay_s: 2.0, ..AlarmConfig::default() };
        let n = losses.len().min(phases.len()).min(acks.len());
        let mut journal_events: Vec<Transition> = Vec::new();
        let (mut j, contents) = Journal::open(&path).expect("journal");
        prop_assert!(contents.entries.is_empty());
        let mut c = AlarmCore::new(&screen, cfg);
        for k in 0..n {
            if k == cut {
                // Kill the process: a new one reads the journal back.
                drop(j);
                let (j2, contents) = Journal::open(&path).expect("reopen");
                j = j2;
                prop_assert_eq!(contents.entries.len(), journal_events.len());
                c = AlarmCore::new(&screen, cfg);
                c.restore(&contents.entries);
            }
            let t = k as f64 * 0.5;
            // Mostly steady, sometimes a transient (suppression).
            let ph = if phases[k] == 0 { phase::COAST_DOWN } else { phase::STEADY };
            c.on_estimate(&estimate(t, losses[k], 0.005, ph), now(t));
            if acks[k] {
                let _ = c.command(&Command { action: OperatorAction::Ack, source: "k1y".into(), operator: "p".into(), duration_s: 0.0 }, now(t));
            }
            let new: Vec<Transition> = c.take_transitions().collect();
            for e in &new {
                j.append(e).expect("append");
            }
            journal_events.extend(new);
        }
        // Sequence numbers: each event once.
        for (i, e) in journal_events.iter().enumerate() {
            prop_assert_eq!(e.seq, i as u64);
        }
        // A raise (an inactive alarm becoming active) never happens to an alarm that is active.
        let mut active = std::collections::HashMap::new();
        for e in &journal_events {
            let was = active.get(&e.source).copied().unwrap_or(false);
            let from_inactive = e.previous_state == "normal" || e.previous_state == "returned-to-normal-unacknowledged";
            prop_assert!(
                !(was && e.active && from_inactive && e.action == "condition"),
                "{} raised again while active (seq {})", e.source, e.seq
            );
            active.insert(e.source.clone(), e.active);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_torn_last_line_is_skipped_with_a_warning_and_never_fatal() {
    let dir = std::env::temp_dir().join(format!("sw-alarm-torn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("alarms.jsonl");
    let screen = ScreenParams::slk3661w();
    let mut c = AlarmCore::new(&screen, AlarmConfig::default());
    let (mut j, _) = Journal::open(&path).expect("journal");
    for k in 0..10 {
        let t = k as f64 * 0.5;
        c.on_estimate(&estimate(t, 0.25, 0.005, phase::STEADY), now(t));
        for e in c.take_transitions() {
            j.append(&e).expect("append");
        }
    }
    drop(j);
    let full = springwatch_alarm::journal::read(&path).expect("read");
    assert!(!full.entries.is_empty() && full.torn.is_none());
    // The PC died in the middle of a write.
    let mut text = std::fs::read_to_string(&path).expect("read");
    text.push_str(r#"{"seq":99,"kind":"spring","sour"#);
    std::fs::write(&path, text).expect("write");
    let (mut j, contents) = Journal::open(&path).expect("a torn line is not fatal");
    assert_eq!(contents.entries, full.entries);
    let torn = contents.torn.expect("torn");
    // What was cut is kept beside the journal.
    let side = dir.join(format!("alarms.jsonl.tail-{}", torn.offset));
    assert_eq!(
        std::fs::read_to_string(&side).expect("side file"),
        r#"{"seq":99,"kind":"spring","sour"#
    );
    // The journal is usable again and clean.
    c.on_estimate(&estimate(6.0, 0.0, 0.005, phase::STEADY), now(20.0));
    let ack = c.command(
        &Command {
            action: OperatorAction::Ack,
            source: "k1y".into(),
            operator: "p".into(),
            duration_s: 0.0,
        },
        now(20.0),
    );
    assert!(ack.is_ok(), "{ack:?}");
    for e in c.take_transitions() {
        j.append(&e).expect("append");
    }
    drop(j);
    let after = springwatch_alarm::journal::read(&path).expect("read");
    assert!(after.torn.is_none() && after.entries.len() > full.entries.len());
    // A corrupt line in the middle is an error naming the line (not silently skipped).
    let mut text = std::fs::read_to_string(&path).expect("read");
    text = text.replacen("\"kind\"", "\"ki", 1);
    std::fs::write(&path, &text).expect("write");
    let err = springwatch_alarm::journal::read(&path).expect_err("corrupt middle line");
    assert!(err.to_string().contains("line 1"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every kind of damaged tail (issue 14) is cut exactly at the end of the last good line, named
/// by line and byte offset; appending afterwards gives a journal that reads back whole.
#[test]
fn any_damaged_tail_is_cut_exactly_at_the_last_good_line() {
    let dir = std::env::temp_dir().join(format!("sw-alarm-tails-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("alarms.jsonl");
    let screen = ScreenParams::slk3661w();
    let mut c = AlarmCore::new(&screen, AlarmConfig::default());
    let mut events = Vec::new();
    for k in 0..10 {
        let t = k as f64 * 0.5;
        c.on_estimate(&estimate(t, 0.25, 0.005, phase::STEADY), now(t));
        events.extend(c.take_transitions());
    }
    assert!(!events.is_empty());
    while events.len() < 3 {
        let mut e = events[events.len() - 1].clone();
        e.seq += 1;
        events.push(e);
    }
    let lines: Vec<String> = events.iter().map(|e| serde_json::to_string(e).expect("json")).collect();
    let good_lf = lines.join("\n") + "\n";
    let good_crlf = lines.join("\r\n") + "\r\n";
    let tails: [&[u8]; 6] = [
        br#"{"seq":99,"kind":"spring","sour"#,
        b"{\"not\": \"an event\"}\n",
        b"\0\0\0\0\0\0\0\0",
        b"\xff\xfe\x00garbage\n\x01\x02",
        b"\n\n  \n{\"half",
        b"{\"seq\":1}\r\n",
    ];
    for (body, what) in [
        (good_lf.as_bytes().to_vec(), "LF"),
        (good_crlf.as_bytes().to_vec(), "CRLF"),
    ] {
        for bom in [false, true] {
            for tail in tails {
                let mut file = if bom { vec![0xEF, 0xBB, 0xBF] } else { Vec::new() };
                file.extend_from_slice(&body);
                let good_len = file.len() as u64;
                file.extend_from_slice(tail);
                std::fs::create_dir_all(&dir).expect("dir");
                std::fs::write(&path, &file).expect("write");
                let read = springwatch_alarm::journal::read(&path).expect("a damaged tail is not fatal");
                assert_eq!(read.entries, events, "{what}, bom {bom}, tail {tail:?}");
                let torn = read.torn.expect("the tail is reported");
                assert_eq!(torn.offset, good_len, "{what}, bom {bom}, tail {tail:?}");
                let blank = tail
                    .iter()
                    .take_while(|b| b.is_ascii_whitespace())
                    .filter(|b| **b == b'\n')
                    .count();
                assert_eq!(torn.line, lines.len() + 1 + blank, "{what}, bom {bom}, tail {tail:?}");
                let (mut j, _) = Journal::open(&path).expect("open cuts the tail");
                assert_eq!(std::fs::metadata(&path).expect("meta").len(), good_len);
                j.append(&events[0]).expect("append");
                drop(j);
                let after = springwatch_alarm::journal::read(&path).expect("whole again");
                assert!(after.torn.is_none(), "{what}, bom {bom}, tail {tail:?}");
                assert_eq!(after.entries.len(), events.len() + 1);
            }
        }
    }
    // A bad line with good lines after it is an error naming its line and byte offset.
    let mut file = lines[0].clone().into_bytes();
    file.extend_from_slice(b"\n\xff\xfe\n");
    file.extend_from_slice(lines[1].as_bytes());
    file.push(b'\n');
    std::fs::write(&path, &file).expect("write");
    let err = springwatch_alarm::journal::read(&path).expect_err("corrupt middle line");
    let at = lines[0].len() + 1;
    assert!(err.to_string().contains(&format!("line 2 (byte {at})")), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A journal path that is a device is refused at once, not read for ever (issue 14).
#[test]
fn a_journal_that_is_not_a_regular_file_is_refused() {
    for dev in ["/dev/zero", "/dev/full", "/dev/null"] {
        let e = springwatch_alarm::journal::read(std::path::Path::new(dev)).expect_err(dev);
        assert!(e.to_string().contains("not a regular file"), "{dev}: {e}");
        let e = Journal::open(std::path::Path::new(dev)).err().expect(dev);
        assert!(e.to_string().contains(dev), "{dev}: {e}");
    }
}

/// A journal that exists with a mode for others (an older build, another tool) is made
/// owner-only when it is opened.
#[test]
fn an_existing_journal_is_made_owner_only() {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("sw-alarm-mode-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("alarms.jsonl");
    std::fs::write(&path, "").expect("journal");
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let _ = Journal::open(&path).expect("open");
    let mode = std::fs::metadata(&path).expect("meta").permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    let _ = std::fs::remove_dir_all(&dir);
}
