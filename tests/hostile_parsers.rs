//! Hostile input for every file parser (issue 14): the screen file, scenarios, the pipeline
//! settings, baselines, recordings and the alarm journal each get `SPRINGWATCH_HOSTILE_CASES`
//! generated inputs (default 10 000; `SPRINGWATCH_HOSTILE_SEED` picks another fixed seed).
//!
//! Most inputs are a valid file with one to three mutations: a value replaced by a hostile one
//! (NaN, inf, −1, 0, 1e308, huge integers, wrong types, odd arrays), a number scaled, a key or row
//! deleted or duplicated, an unknown key or column added, the file truncated, bytes set or
//! inserted (NUL, CR, a BOM, invalid UTF-8). The rest are random bytes and random text from the
//! format's own alphabet. Text that is UTF-8 goes to `from_toml_str`, the rest through a file to
//! `load` (as the programs read it); recordings and journals are always files.
//!
//! Each input must load, and then be sane (every number finite; a screen's M, K, C and rated
//! steady state finite; a scenario's first two frames, simulated on the paper's screen, finite),
//! or be refused with an error that names a key of the file, a line or a byte offset. A panic
//! fails the case; a case that runs for [`CASE_LIMIT`] aborts the run with its input. A recording
//! with one bad cell must be refused naming exactly its line.
//!
//! `cargo test --release --test hostile_parsers` runs it;
//! `SPRINGWATCH_HOSTILE_CASES=100000 cargo test --release --test hostile_parsers` runs more.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{LazyLock, Mutex, OnceLock};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::sample::{Index, select};
use proptest::test_runner::{Config as ProptestConfig, RngSeed, TestCaseError, TestRunner};
use springwatch::pipeline::PipelineConfig;
use springwatch_alarm::Transition;
use springwatch_estimator::baseline::{
    BASELINE_FORMAT, Baseline, DampingCalibration, DataSummary, ExciterCalibration, GroupDamping, GroupReference,
    InertiaCalibration, Reference, SensorCalibration,
};
use springwatch_model::{OperatingPoint, ScreenModel, ScreenParams, steady_state};
use springwatch_producer::recording::{RecordingReader, RecordingWriter};
use springwatch_producer::{PlantSim, Scenario, SimError};
use springwatch_wire::SensorFrame;
use springwatch_wire::alarm::{AlarmKind, AlarmState, OperatorAction, Priority};
use springwatch_wire::frame::quality;

const DEFAULT_CASES: u32 = 10_000;
const DEFAULT_SEED: u64 = 0x5157_2024_0014;
/// A single input parsing for this long is a hang: the run is aborted, naming the input.
const CASE_LIMIT: Duration = Duration::from_secs(30);
/// Where in-memory text says it comes from in errors.
const ORIGIN: &str = "hostile input";

fn env_number<T: std::str::FromStr>(name: &str, default: T) -> T {
    match std::env::var(name) {
        Ok(v) => v
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v:?} is not a number")),
        Err(_) => default,
    }
}

fn proptest_config() -> ProptestConfig {
    ProptestConfig {
        cases: env_number("SPRINGWATCH_HOSTILE_CASES", DEFAULT_CASES),
        rng_seed: RngSeed::Fixed(env_number("SPRINGWATCH_HOSTILE_SEED", DEFAULT_SEED)),
        // A fixed seed reproduces a failure; nothing is written into the source tree.
        failure_persistence: None,
        max_shrink_iters: 4096,
        ..ProptestConfig::default()
    }
}

// ---------------------------------------------------------------------------------------------
// Inputs: a valid file and its mutations, or random bytes.

/// How a format's lines split into values, so that a mutation hits one value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    /// `key = value  # comment`, `[table]`.
    Toml,
    /// Comma-separated cells, one row per line.
    Csv,
    /// One flat JSON object per line.
    JsonLines,
}

#[derive(Debug, Clone)]
enum Mutation {
    /// One value of a line (TOML: the whole value or one token of it; CSV: a cell; JSON: a
    /// member's value) replaced.
    ReplaceValue {
        line: Index,
        value: Index,
        by: String,
    },
    /// One number of a line multiplied.
    ScaleNumber {
        line: Index,
        number: Index,
        factor: f64,
    },
    /// A key, a table header or a row gone.
    DeleteLine(Index),
    /// A line repeated elsewhere (a duplicate key or table, a repeated row).
    DuplicateLine {
        line: Index,
        to: Index,
    },
    /// TOML: an array element gone; CSV: a cell gone; JSON: a member gone.
    DeleteMember {
        line: Index,
        member: Index,
    },
    /// TOML: the line repeated right after itself (a duplicate key); CSV: a cell repeated (one
    /// column too many); JSON: a member repeated.
    DuplicateMember {
        line: Index,
        member: Index,
    },
    /// TOML: `name = 1` before a line; CSV: a trailing junk column; JSON: an extra member.
    UnknownKey {
        line: Index,
        name: &'static str,
    },
    Truncate(Index),
    SetByte {
        at: Index,
        byte: u8,
    },
    InsertBytes {
        at: Index,
        bytes: Vec<u8>,
    },
}

#[derive(Debug, Clone)]
enum Input {
    Mutated {
        base: Index,
        mutations: Vec<Mutation>,
    },
    RandomBytes(Vec<u8>),
    /// Random text from the format's own characters.
    RandomText(Vec<u8>),
}

const TOML_HOSTILE: &[&str] = &[
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "-1",
    "-1.0",
    "0",
    "0.0",
    "-0.0",
    "1e308",
    "-1e308",
    "1.7976931348623157e308",
    "1e154",
    "-1e154",
    "1e-308",
    "5e-324",
    "1e-300",
    "9223372036854775807",
    "-9223372036854775808",
    "9223372036854775808",
    "18446744073709551615",
    "99999999999999999999999",
    "4294967296",
    "0x7fffffff",
    "0o777",
    "0b1",
    "1_000",
    "true",
    "false",
    "\"\"",
    "\"text\"",
    "\"nan\"",
    "'1.0'",
    "\"k9z\"",
    "\"k1y\"",
    "\"5q\"",
    "\"run-up\"",
    "\"gain\"",
    "\"\\u0000\"",
    "\"a b/../c\"",
    "[]",
    "[1.0]",
    "[0.0, 0.0, 0.0]",
    "[1.0, 2.0, 3.0, 4.0]",
    "[nan, nan, nan]",
    "[inf, 1.0, 1.0]",
    "[1e308, 1e308, 1e308]",
    "[-1.0, -1.0, -1.0]",
    "[1e154, 1e154, 1e154]",
    "[[1.0, 0.0, 0.0]]",
    "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]",
    "[\"a\", 1]",
    "[true, false, true]",
    "{}",
    "{ x = 1.0 }",
    "1979-05-27T07:32:00Z",
    "07:32:00",
    "",
    "=",
    "[",
    "\"unterminated",
];

const CSV_HOSTILE: &[&str] = &[
    "",
    " ",
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "infinity",
    "-1",
    "-0",
    "0",
    "+1",
    "1.5",
    "1e308",
    "-1e308",
    "1e39",
    "1e-50",
    "5e-324",
    "4095",
    "4096",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "18446744073709551616",
    "0x10",
    "1_000",
    "1.0.0",
    "1e",
    "--1",
    "abc",
    "\"1.0\"",
    "1,2",
    "\t1",
    "1\r",
];

const JSON_HOSTILE: &[&str] = &[
    "NaN",
    "Infinity",
    "-Infinity",
    "1e400",
    "-1e400",
    "1e308",
    "5e-324",
    "-1",
    "0",
    "-0",
    "1.5",
    "18446744073709551615",
    "18446744073709551616",
    "-9223372036854775809",
    "null",
    "true",
    "false",
    "\"\"",
    "\"x\"",
    "\"unacknowledged\"",
    "\"critical\"",
    "\"spring\"",
    "[]",
    "[1]",
    "{}",
    "{\"a\":1}",
    "\"\\u0000\"",
    "\"\\ud800\"",
    "01",
    "",
];

const FACTORS: &[f64] = &[
    -1.0,
    0.0,
    1e-300,
    1e-12,
    1e-6,
    0.5,
    0.999_999,
    1.000_001,
    2.0,
    10.0,
    1e6,
    1e12,
    1e150,
    1e300,
    f64::INFINITY,
    f64::NAN,
];

const UNKNOWN_NAMES: &[&str] = &[
    "bogus",
    "mass",
    "k1y",
    "seed2",
    "Name",
    "screen_name",
    "x",
    "value",
    "name",
];

/// Byte sequences that break lines, encodings and parsers.
const SPECIAL_BYTES: &[&[u8]] = &[
    b"\0",
    b"\r",
    b"\r\n",
    b"\n",
    b"\xEF\xBB\xBF",
    b"\xFF",
    b"\xC3",
    b"\xED\xA0\x80",
    b"\xF4\x90\x80\x80",
    b"\"",
    b"'",
    b"[",
    b"]",
    b"=",
    b",",
    b"#",
    b"{",
    b"}",
    b":",
    b"\t",
    b" ",
    b"\\",
];

fn alphabet(format: Format) -> &'static [u8] {
    match format {
        Format::Toml => b"[]=\"'#.,{}\n \t0123456789eE+-_abcdefiklmnorstuy",
        Format::Csv => b",\n\r .0123456789eE+-#naifNI_",
        Format::JsonLines => b"{}[]\":,\n .0123456789eE+-truefalsnl_",
    }
}

fn hostile(format: Format) -> BoxedStrategy<String> {
    let list = match format {
        Format::Toml => TOML_HOSTILE,
        Format::Csv => CSV_HOSTILE,
        Format::JsonLines => JSON_HOSTILE,
    };
    prop_oneof![
        5 => select(list).prop_map(str::to_string),
        2 => any::<f64>().prop_map(move |v| number(format, v)),
        1 => any::<i64>().prop_map(|v| v.to_string()),
        1 => any::<u64>().prop_map(|v| v.to_string()),
        1 => proptest::collection::vec(select(alphabet(format)), 0..12)
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]
    .boxed()
}

/// A number as the format writes it (TOML's `nan`/`inf`; Rust's shortest round-trip form).
fn number(format: Format, v: f64) -> String {
    match (format, v) {
        (Format::Toml, v) if v.is_nan() => "nan".to_string(),
        (Format::Toml, v) if v.is_infinite() => if v > 0.0 { "inf" } else { "-inf" }.to_string(),
        (_, v) => format!("{v:?}"),
    }
}

fn mutation(format: Format) -> BoxedStrategy<Mutation> {
    let bytes = prop_oneof![
        3 => select(SPECIAL_BYTES).prop_map(<[u8]>::to_vec),
        1 => proptest::collection::vec(any::<u8>(), 1..8),
    ];
    prop_oneof![
        8 => (any::<Index>(), any::<Index>(), hostile(format))
            .prop_map(|(line, value, by)| Mutation::ReplaceValue { line, value, by }),
        4 => (any::<Index>(), any::<Index>(), select(FACTORS))
            .prop_map(|(line, number, factor)| Mutation::ScaleNumber { line, number, factor }),
        2 => any::<Index>().prop_map(Mutation::DeleteLine),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(line, to)| Mutation::DuplicateLine { line, to }),
        2 => (any::<Index>(), any::<Index>()).prop_map(|(line, member)| Mutation::DeleteMember { line, member }),
        1 => (any::<Index>(), any::<Index>()).prop_map(|(line, member)| Mutation::DuplicateMember { line, member }),
        2 => (any::<Index>(), select(UNKNOWN_NAMES)).prop_map(|(line, name)| Mutation::UnknownKey { line, name }),
        2 => any::<Index>().prop_map(Mutation::Truncate),
        2 => (any::<Index>(), any::<u8>()).prop_map(|(at, byte)| Mutation::SetByte { at, byte }),
        2 => (any::<Index>(), bytes).prop_map(|(at, bytes)| Mutation::InsertBytes { at, bytes }),
    ]
    .boxed()
}

fn input(format: Format) -> BoxedStrategy<Input> {
    prop_oneof![
        16 => (any::<Index>(), proptest::collection::vec(mutation(format), 1..4))
            .prop_map(|(base, mutations)| Input::Mutated { base, mutations }),
        1 => proptest::collection::vec(any::<u8>(), 0..600).prop_map(Input::RandomBytes),
        1 => proptest::collection::vec(select(alphabet(format)), 0..600).prop_map(Input::RandomText),
    ]
    .boxed()
}

impl Input {
    fn build(&self, bases: &[Vec<u8>], format: Format) -> Vec<u8> {
        match self {
            Input::RandomBytes(b) | Input::RandomText(b) => b.clone(),
            Input::Mutated { base, mutations } => {
                let mut text = bases[base.index(bases.len())].clone();
                for m in mutations {
                    text = m.apply(&text, format);
                }
                text
            }
        }
    }
}

/// The lines of `text`, each with its line end.
fn split_lines(text: &[u8]) -> Vec<Vec<u8>> {
    text.split_inclusive(|b| *b == b'\n').map(<[u8]>::to_vec).collect()
}

/// A line without its LF or CRLF.
fn content_len(line: &[u8]) -> usize {
    let mut n = line.len();
    if n > 0 && line[n - 1] == b'\n' {
        n -= 1;
    }
    if n > 0 && line[n - 1] == b'\r' {
        n -= 1;
    }
    n
}

/// Byte ranges of `line[start..end]` split at `sep` outside strings and brackets.
fn split_outside(line: &[u8], start: usize, end: usize, sep: u8) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let (mut depth, mut quote, mut escaped, mut from) = (0i32, None::<u8>, false, start);
    for i in start..end {
        let b = line[i];
        match quote {
            Some(q) => {
                if escaped {
                    escaped = false;
                } else if b == b'\\' && q == b'"' {
                    escaped = true;
                } else if b == q {
                    quote = None;
                }
            }
            None => match b {
                b'"' | b'\'' => quote = Some(b),
                b'[' | b'{' => depth += 1,
                b']' | b'}' => depth -= 1,
                _ if b == sep && depth == 0 => {
                    out.push((from, i));
                    from = i + 1;
                }
                _ => {}
            },
        }
    }
    out.push((from, end));
    out
}

fn trim_range(line: &[u8], (mut a, mut b): (usize, usize)) -> (usize, usize) {
    while a < b && line[a].is_ascii_whitespace() {
        a += 1;
    }
    while b > a && line[b - 1].is_ascii_whitespace() {
        b -= 1;
    }
    (a, b)
}

/// TOML: the value of a `key = value` line, without its comment.
fn toml_value(line: &[u8]) -> Option<(usize, usize)> {
    let end = content_len(line);
    let first = line[..end].iter().position(|b| !b.is_ascii_whitespace())?;
    if matches!(line[first], b'#' | b'[') {
        return None;
    }
    let eq = line[..end].iter().position(|b| *b == b'=')?;
    // The comment starts at the first `#` outside a string.
    let parts = split_outside(line, eq + 1, end, b'#');
    Some(trim_range(line, parts[0]))
}

/// The members of a line: TOML array elements, CSV cells, JSON object members.
fn members(line: &[u8], format: Format) -> Vec<(usize, usize)> {
    let end = content_len(line);
    match format {
        Format::Toml => match toml_value(line) {
            Some((a, b)) if b > a + 1 && line[a] == b'[' && line[b - 1] == b']' => {
                split_outside(line, a + 1, b - 1, b',')
            }
            _ => Vec::new(),
        },
        Format::Csv => split_outside(line, 0, end, b','),
        Format::JsonLines => {
            let open = line[..end].iter().position(|b| *b == b'{');
            let close = line[..end].iter().rposition(|b| *b == b'}');
            match (open, close) {
                (Some(a), Some(b)) if a < b => split_outside(line, a + 1, b, b','),
                _ => Vec::new(),
            }
        }
    }
}

/// The values of a line a replacement may hit.
fn values(line: &[u8], format: Format) -> Vec<(usize, usize)> {
    match format {
        Format::Toml => {
            let Some((a, b)) = toml_value(line) else {
                return Vec::new();
            };
            let mut v = vec![(a, b)];
            v.extend(tokens(line, a, b));
            v
        }
        Format::Csv => members(line, format),
        Format::JsonLines => members(line, format)
            .into_iter()
            .filter_map(|(a, b)| {
                let colon = split_outside(line, a, b, b':');
                (colon.len() >= 2).then(|| trim_range(line, (colon[1].0, b)))
            })
            .collect(),
    }
}

/// Runs of number-like characters (numbers, `nan`, `true`, names) in `line[a..b]`.
fn tokens(line: &[u8], a: usize, b: usize) -> Vec<(usize, usize)> {
    let is_token = |c: u8| c.is_ascii_alphanumeric() || matches!(c, b'.' | b'+' | b'-' | b'_');
    let mut out = Vec::new();
    let mut i = a;
    while i < b {
        if is_token(line[i]) {
            let s = i;
            while i < b && is_token(line[i]) {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

fn numbers(line: &[u8], format: Format) -> Vec<(usize, usize, f64)> {
    let spans = match format {
        Format::Toml => toml_value(line).map(|(a, b)| tokens(line, a, b)).unwrap_or_default(),
        _ => values(line, format)
            .into_iter()
            .flat_map(|(a, b)| tokens(line, a, b))
            .collect(),
    };
    spans
        .into_iter()
        .filter_map(|(a, b)| {
            let s = String::from_utf8_lossy(&line[a..b]).replace('_', "");
            let starts_numeric = s
                .bytes()
                .next()
                .is_some_and(|c| c.is_ascii_digit() || c == b'-' || c == b'+');
            let v = s.parse::<f64>().ok().filter(|_| starts_numeric)?;
            Some((a, b, v))
        })
        .collect()
}

fn splice(line: &[u8], (a, b): (usize, usize), by: &[u8]) -> Vec<u8> {
    [&line[..a], by, &line[b..]].concat()
}

/// Picks one of `n` things, or none if there are none.
fn pick(index: &Index, n: usize) -> Option<usize> {
    (n > 0).then(|| index.index(n))
}

impl Mutation {
    fn apply(&self, text: &[u8], format: Format) -> Vec<u8> {
        let mut lines = split_lines(text);
        let with = |lines: &Vec<Vec<u8>>, f: &dyn Fn(&[u8]) -> bool| -> Vec<usize> {
            (0..lines.len()).filter(|&i| f(&lines[i])).collect()
        };
        match self {
            Mutation::ReplaceValue { line, value, by } => {
                let candidates = with(&lines, &|l| !values(l, format).is_empty());
                if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                    let v = values(&lines[i], format);
                    let span = v[value.index(v.len())];
                    lines[i] = splice(&lines[i], span, by.as_bytes());
                }
            }
            Mutation::ScaleNumber {
                line,
                number: n,
                factor,
            } => {
                let candidates = with(&lines, &|l| !numbers(l, format).is_empty());
                if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                    let v = numbers(&lines[i], format);
                    let (a, b, x) = v[n.index(v.len())];
                    lines[i] = splice(&lines[i], (a, b), number(format, x * factor).as_bytes());
                }
            }
            Mutation::DeleteLine(line) => {
                if let Some(i) = pick(line, lines.len()) {
                    lines.remove(i);
                }
            }
            Mutation::DuplicateLine { line, to } => {
                if let Some(i) = pick(line, lines.len()) {
                    let mut copy = lines[i].clone();
                    if !copy.ends_with(b"\n") {
                        copy.push(b'\n');
                    }
                    let at = to.index(lines.len() + 1);
                    lines.insert(at, copy);
                }
            }
            Mutation::DeleteMember { line, member } => {
                let candidates = with(&lines, &|l| members(l, format).len() > 1);
                if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                    let m = members(&lines[i], format);
                    let k = member.index(m.len());
                    // The member and the separator after it (before it, for the last).
                    let span = if k + 1 < m.len() {
                        (m[k].0, m[k + 1].0)
                    } else {
                        (m[k - 1].1, m[k].1)
                    };
                    lines[i] = splice(&lines[i], span, b"");
                }
            }
            Mutation::DuplicateMember { line, member } => {
                if format == Format::Toml {
                    let candidates = with(&lines, &|l| toml_value(l).is_some());
                    if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                        let mut copy = lines[i].clone();
                        if !copy.ends_with(b"\n") {
                            copy.push(b'\n');
                        }
                        lines.insert(i + 1, copy);
                    }
                } else {
                    let candidates = with(&lines, &|l| !members(l, format).is_empty());
                    if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                        let m = members(&lines[i], format);
                        let (a, b) = m[member.index(m.len())];
                        let copy = [&lines[i][a..b], b","].concat();
                        lines[i] = splice(&lines[i], (a, a), &copy);
                    }
                }
            }
            Mutation::UnknownKey { line, name } => match format {
                Format::Toml => {
                    let at = line.index(lines.len() + 1);
                    lines.insert(at, format!("{name} = 1\n").into_bytes());
                }
                Format::Csv => {
                    if let Some(i) = pick(line, lines.len()) {
                        let end = content_len(&lines[i]);
                        lines[i] = splice(&lines[i], (end, end), format!(",{name}").as_bytes());
                    }
                }
                Format::JsonLines => {
                    let candidates = with(&lines, &|l| l.contains(&b'{'));
                    if let Some(i) = pick(line, candidates.len()).map(|k| candidates[k]) {
                        let open = lines[i].iter().position(|b| *b == b'{').map_or(0, |p| p + 1);
                        lines[i] = splice(&lines[i], (open, open), format!("\"{name}\":1,").as_bytes());
                    }
                }
            },
            Mutation::Truncate(at) => {
                let mut t = lines.concat();
                t.truncate(at.index(t.len().max(1)));
                return t;
            }
            Mutation::SetByte { at, byte } => {
                let mut t = lines.concat();
                if let Some(i) = pick(at, t.len()) {
                    t[i] = *byte;
                }
                return t;
            }
            Mutation::InsertBytes { at, bytes } => {
                let mut t = lines.concat();
                let i = at.index(t.len() + 1);
                t.splice(i..i, bytes.iter().copied());
                return t;
            }
        }
        lines.concat()
    }
}

// ---------------------------------------------------------------------------------------------
// The checks.

/// The error and its sources, as `{:#}` shows them.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut source = e.source();
    while let Some(inner) = source {
        s.push_str(": ");
        s.push_str(&inner.to_string());
        source = inner.source();
    }
    s
}

/// Every key and table name of TOML text (segments of dotted keys one by one).
fn toml_keys(text: &[u8]) -> BTreeSet<String> {
    let mut keys = BTreeSet::new();
    for line in String::from_utf8_lossy(text).lines() {
        let line = line.trim();
        let names = if let Some(table) = line.strip_prefix('[') {
            table.trim_start_matches('[').split(']').next().unwrap_or("")
        } else if let Some((lhs, _)) = line.split_once('=') {
            lhs
        } else {
            continue;
        };
        for k in names.split('.') {
            keys.insert(k.trim().trim_matches(|c| c == '"' || c == '\'').to_string());
        }
    }
    keys
}

/// Whether `word` is followed by a number somewhere in `msg` ("line 3", "byte 120").
fn number_follows(msg: &str, word: &str) -> bool {
    msg.match_indices(word)
        .any(|(i, _)| msg[i + word.len()..].starts_with(|c: char| c.is_ascii_digit()))
}

/// `support[2].stiffness_n_per_m[1]`: every segment a known key.
fn key_path_is_known(path: &str, known: &BTreeSet<String>) -> bool {
    !path.is_empty()
        && path.split('.').all(|segment| {
            let name = segment.split('[').next().unwrap_or("");
            known.contains(name)
        })
}

/// A config error names where it is: a line, a byte offset, or a key path of the file (the
/// `at \`key\`` of a parse error, or every key of a list of invalid values).
fn names_where(msg: &str, known: &BTreeSet<String>) -> bool {
    if ["line ", "byte ", "offset "].iter().any(|w| number_follows(msg, w)) {
        return true;
    }
    if let Some((_, rest)) = msg.split_once(": at `") {
        let Some((path, message)) = rest.split_once('`') else {
            return false;
        };
        if path == "(top level)" {
            // `missing field \`seed\``, `unknown field \`bogus\``.
            let named = message.split('`').nth(1);
            return named.is_some_and(|k| known.contains(k));
        }
        return key_path_is_known(path, known);
    }
    let problems: Vec<&str> = msg
        .lines()
        .skip(1)
        .filter_map(|l| l.trim_start().split_once(" = ").map(|(k, _)| k))
        .collect();
    !problems.is_empty() && problems.iter().all(|p| key_path_is_known(p, known))
}

/// `NaN` or `inf` anywhere in a value's `Debug` form outside its strings.
fn non_finite_in_debug(debug: &str) -> Option<String> {
    let b = debug.as_bytes();
    let (mut i, mut in_string) = (0, false);
    while i < b.len() {
        let c = b[i];
        if in_string {
            if c == b'\\' {
                i += 1;
            } else if c == b'"' {
                in_string = false;
            }
            i += 1;
            continue;
        }
        if c == b'"' {
            in_string = true;
            i += 1;
            continue;
        }
        if c.is_ascii_alphanumeric() || c == b'.' || c == b'-' || c == b'_' {
            let s = i;
            while i < b.len() && (b[i].is_ascii_alphanumeric() || matches!(b[i], b'.' | b'-' | b'_' | b'+')) {
                i += 1;
            }
            let token = &debug[s..i];
            if matches!(token, "NaN" | "inf" | "-inf") {
                let from = debug[..s].char_indices().rev().nth(40).map_or(0, |(k, _)| k);
                return Some(format!("…{}", &debug[from..i]));
            }
            continue;
        }
        i += 1;
    }
    None
}

fn sane_debug(what: &str, value: &impl std::fmt::Debug) -> Result<(), String> {
    match non_finite_in_debug(&format!("{value:?}")) {
        Some(at) => Err(format!("loaded {what} holds a non-finite number: {at}")),
        None => Ok(()),
    }
}

/// A loaded screen: every number finite, and M, K, C and the force finite.
fn sane_screen(p: &ScreenParams) -> Result<(), String> {
    sane_debug("screen", p)?;
    let model = ScreenModel::new(p);
    let mass = model.mass_matrix(p.body.mass_kg);
    let stiffness = model.stiffness_matrix(&p.stiffness_n_per_m());
    let damping = model.damping_matrix(&mass, &stiffness);
    let finite = |name: &str, ok: bool| {
        if ok {
            Ok(())
        } else {
            Err(format!("loaded screen: {name} not finite"))
        }
    };
    finite("M", mass.iter().all(|x| x.is_finite()))?;
    finite("K", stiffness.iter().all(|x| x.is_finite()))?;
    finite("C", damping.iter().all(|x| x.is_finite()))?;
    finite("force shape", model.force_shape.iter().all(|x| x.is_finite()))?;
    finite("M⁻¹", mass.diagonal().iter().all(|x| x.recip().is_finite()))?;
    let moment = model.exciter_static_moment_kg_m;
    finite("exciter static moment", moment.is_finite() && moment > 0.0)?;
    // The physics at the rated point: a response (singular only undamped at a resonance).
    let undamped = p.damping.alpha == 0.0 && p.damping.beta == 0.0;
    match steady_state(&model, &OperatingPoint::rated(&model)) {
        Ok(s) if s.dof.iter().all(|z| z.re.is_finite() && z.im.is_finite()) => Ok(()),
        Err(_) if undamped => Ok(()),
        other => Err(format!("loaded screen: no steady state at the rated speed: {other:?}")),
    }
}

/// A loaded scenario: every number finite, and its first frames, simulated on the paper's
/// screen, finite (NaN only where a dropout is flagged).
fn sane_scenario(s: &Scenario) -> Result<(), String> {
    sane_debug("scenario", s)?;
    if !(s.total_samples() >= 1 && (1..=springwatch_wire::MAX_FRAME_LEN).contains(&s.frame_len)) {
        return Err(format!(
            "loaded scenario: {} samples in frames of {}",
            s.total_samples(),
            s.frame_len
        ));
    }
    let mut sim = match PlantSim::new(&PAPER_SCREEN, s) {
        Ok(sim) => sim,
        // Named by its key (the simulation knows the screen's mass, the parser does not).
        Err(SimError::LoadBelowHalfMass { .. }) => return Ok(()),
        Err(e) => return Err(format!("loaded scenario cannot be simulated: {e}")),
    };
    let mut frame = SensorFrame::boxed_zeroed();
    for _ in 0..2 {
        match sim.fill_frame(&mut frame) {
            Ok(Some(_)) => {}
            Ok(None) => break,
            Err(e) => return Err(format!("loaded scenario: simulation failed: {e}")),
        }
        for i in 0..frame.len() {
            let dropout = |c: usize| frame.channel_quality[c] & quality::DROPOUT != 0;
            let accel_ok = (0..12).all(|c| frame.accel_m_s2[i][c].is_finite() || dropout(c));
            if !(accel_ok && frame.tach_angle_rad[i].is_finite() && frame.tach_speed_rad_s[i].is_finite()) {
                return Err(format!(
                    "loaded scenario: frame {} sample {i} not finite: {:?}",
                    frame.seq, frame.accel_m_s2[i]
                ));
            }
        }
    }
    Ok(())
}

static PAPER_SCREEN: LazyLock<ScreenParams> = LazyLock::new(ScreenParams::slk3661w);

/// Tallies, and the scratch directory of one parser's run.
struct Run {
    name: &'static str,
    dir: PathBuf,
    loaded: AtomicUsize,
    refused: AtomicUsize,
    files: AtomicUsize,
}

/// One case's file, removed when the case is done. A new file each time: rewriting one file in
/// place makes ext4 flush it to disk (its replace-by-truncate heuristic), ten times slower.
struct ScratchFile(PathBuf);

impl std::ops::Deref for ScratchFile {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for ScratchFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

impl Run {
    fn new(name: &'static str) -> Run {
        let dir = std::env::temp_dir().join(format!("springwatch-hostile-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        Run {
            name,
            dir,
            loaded: AtomicUsize::new(0),
            refused: AtomicUsize::new(0),
            files: AtomicUsize::new(0),
        }
    }

    fn file(&self, name: &str, bytes: &[u8]) -> ScratchFile {
        let n = self.files.fetch_add(1, Ordering::Relaxed);
        let path = self.dir.join(format!("{n}-{name}"));
        std::fs::write(&path, bytes).expect("scratch file");
        ScratchFile(path)
    }

    /// Counts the outcome; a refusal must name where it is.
    fn judge(
        &self,
        bytes: &[u8],
        outcome: Result<Result<(), String>, String>,
        names_where: impl FnOnce(&str) -> bool,
    ) -> Result<(), TestCaseError> {
        let shown = || String::from_utf8_lossy(bytes).into_owned();
        match outcome {
            Ok(Ok(())) => {
                self.loaded.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Ok(Err(insane)) => Err(TestCaseError::fail(format!("{insane}\ninput: {:?}", shown()))),
            Err(msg) => {
                self.refused.fetch_add(1, Ordering::Relaxed);
                if names_where(&msg) {
                    Ok(())
                } else {
                    Err(TestCaseError::fail(format!(
                        "refused without naming a key, line or offset: {msg}\ninput: {:?}",
                        shown()
                    )))
                }
            }
        }
    }

    /// Runs the generated cases through `check`; panics with the minimal failing input.
    fn cases(&self, format: Format, bases: &[Vec<u8>], check: impl Fn(&[u8]) -> Result<(), TestCaseError>) {
        let start = Instant::now();
        let mut runner = TestRunner::new(proptest_config());
        let result = runner.run(&input(format), |input| {
            let bytes = input.build(bases, format);
            watched(self.name, &bytes, || check(&bytes))
        });
        eprintln!(
            "{}: {} loaded, {} refused ({} cases incl. shrinking) in {:.1} s",
            self.name,
            self.loaded.load(Ordering::Relaxed),
            self.refused.load(Ordering::Relaxed),
            self.loaded.load(Ordering::Relaxed) + self.refused.load(Ordering::Relaxed),
            start.elapsed().as_secs_f64()
        );
        if let Err(e) = result {
            panic!("{}: {e}", self.name);
        }
        assert!(
            self.loaded.load(Ordering::Relaxed) > 0 && self.refused.load(Ordering::Relaxed) > 0,
            "{}: the generator should produce both loadable and refused inputs",
            self.name
        );
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The inputs being parsed now, by parser: since when, and the input.
type InFlight = HashMap<&'static str, (Instant, Vec<u8>)>;

/// A watchdog aborts the run if one input takes too long.
static IN_FLIGHT: LazyLock<Mutex<InFlight>> = LazyLock::new(Default::default);

fn watched<T>(parser: &'static str, bytes: &[u8], f: impl FnOnce() -> T) -> T {
    static WATCHDOG: OnceLock<()> = OnceLock::new();
    WATCHDOG.get_or_init(|| {
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(Duration::from_millis(500));
                let in_flight = IN_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
                for (parser, (since, bytes)) in in_flight.iter() {
                    if since.elapsed() > CASE_LIMIT {
                        eprintln!(
                            "{parser}: one input has been parsing for {:?} (a hang): {:?}",
                            since.elapsed(),
                            String::from_utf8_lossy(bytes)
                        );
                        std::process::abort();
                    }
                }
            }
        });
    });
    let lock = || IN_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    lock().insert(parser, (Instant::now(), bytes.to_vec()));
    let out = f();
    lock().remove(parser);
    out
}

/// Catches a panic as a failed case, with the input that caused it.
fn no_panic<T>(bytes: &[u8], f: impl FnOnce() -> T) -> Result<T, TestCaseError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| {
        let what = p
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default();
        TestCaseError::fail(format!(
            "parser panicked ({what}) on input {:?}",
            String::from_utf8_lossy(bytes)
        ))
    })
}

// ---------------------------------------------------------------------------------------------
// The valid files the mutations start from.

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The shipped screens, and the paper's with every optional key.
static SCREENS: LazyLock<Vec<Vec<u8>>> = LazyLock::new(|| {
    let mut screens: Vec<Vec<u8>> = ["configs/slk3661w.toml", "configs/slk3661w-light.toml"]
        .iter()
        .map(|p| read(&repo(p)))
        .collect();
    let mut full = screens[0].clone();
    full.extend_from_slice(
        b"\n[uncertainty]\nforce_rel = 0.03\ndamping_rel = 0.3\ninertia_rel = 0.02\nsensor_gain_rel = 0.02\n\
          tach_phase_deg = 0.5\nsensor_misalignment_deg = 1.0\n",
    );
    screens.push(full);
    screens
});

/// A scenario with every optional key the shipped ones leave out.
const FULL_SCENARIO: &str = r#"name = "full"
description = "every key"
screen = "../slk3661w.toml"
seed = 7
sample_rate_hz = 2048.0
frame_len = 128

[[phase]]
kind = "run-up"
duration_s = 4.0
[[phase]]
kind = "steady"
duration_s = 20.0
[[phase]]
kind = "coast-down"
duration_s = 4.0
[[phase]]
kind = "stopped"
duration_s = 1.0

[[spring_change]]
spring = "k2x"
at_s = 10.0
factor = 0.8
ramp_s = 5.0

[[load_change]]
at_s = 12.0
delta_kg = -300.0

[ambient]
force_rms_n = 1500.0
moment_rms_n_m = 400.0

[sensors]
noise_density_g_per_sqrt_hz = 2e-4

[[sensors.fault]]
channel = "3x"
at_s = 15.0
kind = "stuck"
value = 0.0
duration_s = 2.0

[[sensors.fault]]
channel = "2y"
at_s = 5.0
kind = "gain"
value = 1.1

[[sensors.fault]]
channel = "4z"
at_s = 6.0
kind = "bias"
value = -0.5
duration_s = 1.0

[[sensors.fault]]
channel = "1z"
at_s = 7.0
kind = "dropout"

[plant]
force_factor = 0.97
damping_factor = 1.3
inertia_factor = [0.98, 1.02, 0.98]
tach_phase_deg = 0.5
sensor_gain = [1.0, 1.01, 0.99, 1.0, 1.02, 0.98, 1.0, 1.0, 1.0, 0.97, 1.03, 1.0]
sensor_misalignment_deg = 1.0
"#;

static SCENARIOS: LazyLock<Vec<Vec<u8>>> = LazyLock::new(|| {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(repo("configs/scenarios"))
        .expect("configs/scenarios")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    paths.sort();
    let mut scenarios: Vec<Vec<u8>> = paths.iter().map(|p| read(p)).collect();
    scenarios.push(FULL_SCENARIO.as_bytes().to_vec());
    scenarios
});

/// A commissioning baseline for the paper's screen, as `springwatch commission` writes one.
fn baseline() -> Baseline {
    let groups = ["k1x+k3x", "k1y+k3y", "k1z+k3z", "k2x+k4x", "k2y+k4y", "k2z+k4z"];
    Baseline {
        format: BASELINE_FORMAT,
        screen: "slk3661w".to_string(),
        created_unix_s: 1_800_000_000,
        data: DataSummary {
            source: "recording healthy.csv".to_string(),
            duration_s: 600.0,
            steady_s: 560.0,
            transient_s: 40.0,
            transients: 2,
            rigid_residual_rel_before: 0.031,
            rigid_residual_rel_after: 0.0012,
            iterations: 7,
        },
        exciter: ExciterCalibration {
            force_factor: 0.97,
            force_factor_sigma: 0.002,
            tach_phase_offset_deg: 0.5,
            tach_phase_offset_sigma_deg: 0.01,
        },
        damping: DampingCalibration {
            alpha_per_s: 0.026,
            alpha_sigma_per_s: 0.001,
            group: groups
                .iter()
                .map(|g| GroupDamping {
                    group: g.to_string(),
                    beta_s: 0.021,
                    beta_sigma_s: 0.0004,
                    determined: true,
                })
                .collect(),
        },
        inertia: InertiaCalibration {
            inertia_kg_m2: [34_500.0, 31_200.0, 32_100.0],
            sigma_kg_m2: [120.0, 95.0, 130.0],
            determined: [true, true, false],
        },
        sensor: (1..=4)
            .map(|s| SensorCalibration {
                support: s,
                correction: [[1.01, 0.002, -0.001], [-0.002, 0.99, 0.003], [0.001, -0.003, 1.02]],
                gain: [0.99, 1.01, 0.98],
                gain_sigma: [0.001, 0.0008, 0.0012],
                misalignment_deg: [0.4, 1.1, 0.2],
            })
            .collect(),
        reference: Reference {
            mass_kg: 18_900.0,
            mass_sigma_kg: 25.0,
            group: groups
                .iter()
                .map(|g| GroupReference {
                    group: g.to_string(),
                    stiffness_n_per_m: 1.2e6,
                    sigma_n_per_m: 4_000.0,
                    fit_stiffness_n_per_m: 1.19e6,
                    fit_sigma_n_per_m: 5_000.0,
                })
                .collect(),
        },
    }
}

/// A short recording: three frames of a few samples, one with a dropout.
fn recording(path: &Path) -> Vec<u8> {
    let mut w = RecordingWriter::create(path, "slk3661w").expect("recording");
    let mut f = SensorFrame::boxed_zeroed();
    for k in 0..3u64 {
        f.seq = 40 + k;
        f.flags = 4;
        f.frame_len = 4;
        f.sample_rate_hz = 10240.0;
        f.first_sample_index = 1000 + 4 * k;
        f.t0_s = f.first_sample_index as f64 / f.sample_rate_hz;
        f.channel_quality = [0; 12];
        for i in 0..f.len() {
            for c in 0..12 {
                f.accel_m_s2[i][c] = ((i * 12 + c) as f32 * 0.37).sin() * 9.81;
            }
            f.tach_angle_rad[i] = (f.first_sample_index as f64 + i as f64) * 0.0091;
            f.tach_speed_rad_s[i] = 93.12;
        }
        if k == 1 {
            f.accel_m_s2[2][4] = f32::NAN;
            f.channel_quality[4] = quality::DROPOUT;
        }
        w.write_frame(&f).expect("write");
    }
    w.finish().expect("finish");
    read(path)
}

fn transition(seq: u64, source: &str, state: AlarmState, previous_state: AlarmState) -> Transition {
    Transition {
        seq,
        kind: AlarmKind::Spring,
        source: source.to_string(),
        state,
        previous_state,
        priority: Priority::Alarm,
        action: OperatorAction::Condition,
        operator: String::new(),
        message: format!("{source} lost 21 %"),
        loss: 0.21,
        loss_sigma: 0.01,
        loss_bound: 0.19,
        first_crossed_s: 30.5,
        first_crossed_unix_ms: 1_800_000_000_000,
        t_s: 32.0 + seq as f64,
        unix_ms: 1_800_000_001_500 + seq,
        shelved_until_unix_ms: 0,
        opinion: source.to_string(),
        opinion_agrees: true,
        active: true,
        acknowledged: false,
        input_seq: 99 + seq,
    }
}

fn journal() -> Vec<u8> {
    let events = [
        transition(1, "k1y", AlarmState::Unacknowledged, AlarmState::Normal),
        transition(2, "k3y", AlarmState::Unacknowledged, AlarmState::Normal),
        transition(3, "k1y", AlarmState::Acknowledged, AlarmState::Unacknowledged),
        transition(4, "k3y", AlarmState::Normal, AlarmState::Unacknowledged),
    ];
    let mut out = Vec::new();
    for t in &events {
        serde_json::to_writer(&mut out, t).expect("json");
        out.push(b'\n');
    }
    out
}

// ---------------------------------------------------------------------------------------------
// One test per parser.

/// A TOML config parser: from the text if it is UTF-8, else from a file (as the programs read
/// it); the error's text.
fn toml_outcome<T>(
    run: &Run,
    bytes: &[u8],
    from_str: impl FnOnce(&str) -> Result<T, String>,
    load: impl FnOnce(&Path) -> Result<T, String>,
    sane: impl FnOnce(&T) -> Result<(), String>,
) -> Result<Result<(), String>, String> {
    let loaded = match std::str::from_utf8(bytes) {
        Ok(text) => from_str(text),
        Err(_) => load(&run.file("config.toml", bytes)),
    };
    loaded.map(|v| sane(&v))
}

fn toml_cases<T>(
    name: &'static str,
    bases: &[Vec<u8>],
    from_str: impl Fn(&str) -> Result<T, String>,
    load: impl Fn(&Path) -> Result<T, String>,
    sane: impl Fn(&T) -> Result<(), String>,
) {
    for b in bases {
        let text = std::str::from_utf8(b).expect("utf-8 base");
        if let Err(e) = from_str(text) {
            panic!("{name}: a base file does not load: {e}");
        }
    }
    let schema = bases.iter().fold(BTreeSet::new(), |mut k, b| {
        k.extend(toml_keys(b));
        k
    });
    let run = Run::new(name);
    run.cases(Format::Toml, bases, |bytes| {
        let outcome = no_panic(bytes, || toml_outcome(&run, bytes, &from_str, &load, &sane))?;
        let mut known = schema.clone();
        known.extend(toml_keys(bytes));
        run.judge(bytes, outcome, |msg| names_where(msg, &known))
    });
}

#[test]
fn screen_files() {
    toml_cases(
        "screen",
        &SCREENS,
        |text| ScreenParams::from_toml_str(text, ORIGIN).map_err(|e| error_chain(&e)),
        |path| ScreenParams::load(path).map_err(|e| error_chain(&e)),
        sane_screen,
    );
}

#[test]
fn scenario_files() {
    toml_cases(
        "scenario",
        &SCENARIOS,
        |text| Scenario::from_toml_str(text, ORIGIN).map_err(|e| error_chain(&e)),
        |path| Scenario::load(path).map_err(|e| error_chain(&e)),
        sane_scenario,
    );
}

#[test]
fn pipeline_settings() {
    toml_cases(
        "pipeline",
        &[read(&repo("configs/pipeline.toml"))],
        |text| PipelineConfig::from_toml_str(text, ORIGIN).map_err(|e| error_chain(&e)),
        |path| PipelineConfig::load(path).map_err(|e| error_chain(&e)),
        |p| sane_debug("pipeline settings", p),
    );
}

#[test]
fn baseline_files() {
    toml_cases(
        "baseline",
        &[baseline().to_toml().into_bytes()],
        |text| Baseline::from_toml_str(text, ORIGIN).map_err(|e| error_chain(&e)),
        |path| Baseline::load(path).map_err(|e| error_chain(&e)),
        |b| sane_debug("baseline", b),
    );
}

/// Reads a whole recording; the number of frames.
fn read_recording(path: &Path, max_frames: usize) -> Result<Result<(), String>, String> {
    let mut reader = RecordingReader::open(path).map_err(|e| error_chain(&e))?;
    let mut frame = SensorFrame::boxed_zeroed();
    let mut frames = 0;
    while reader.read_frame(&mut frame).map_err(|e| error_chain(&e))? {
        frames += 1;
        if frames > max_frames {
            return Ok(Err(format!("{frames} frames from {max_frames} rows")));
        }
        if let Err(e) = frame.validate() {
            return Ok(Err(format!("frame {} read but invalid: {e}", frame.seq)));
        }
    }
    Ok(Ok(()))
}

/// `PATH:LINE:` at the start of a recording error.
fn names_recording_line(msg: &str, path: &Path) -> Option<usize> {
    let rest = msg.strip_prefix(&format!("{}:", path.display()))?;
    let (line, _) = rest.split_once(':')?;
    line.parse().ok()
}

#[test]
fn recordings() {
    let run = Run::new("recording");
    let base = recording(&run.dir.join("base.csv"));
    let rows = base.iter().filter(|b| **b == b'\n').count();
    run.cases(Format::Csv, &[base], |bytes| {
        let path = run.file("recording.csv", bytes);
        let outcome = no_panic(bytes, || read_recording(&path, rows * 2 + 8))?;
        run.judge(bytes, outcome, |msg| {
            names_recording_line(msg, &path).is_some_and(|l| l >= 1)
        })
    });
}

/// Values no column of a recording reads as a number.
const NOT_A_NUMBER: &[&str] = &["", "abc", "1.0.0", "1e", "--1", "0x1f", "1 2", "\"1\""];

/// A recording with one bad cell is refused naming exactly that line, whichever column it is
/// in (issue 14: every field of every row is parsed).
#[test]
fn a_bad_cell_in_a_recording_is_refused_at_its_line() {
    let run = Run::new("recording-cell");
    let base = recording(&run.dir.join("base.csv"));
    let lines = split_lines(&base);
    let first_data = 1 + lines.iter().position(|l| l.starts_with(b"frame_seq,")).expect("header");
    let columns = members(&lines[first_data - 1], Format::Csv).len();
    let strategy = (first_data..lines.len(), 0..columns, select(NOT_A_NUMBER));
    let mut runner = TestRunner::new(ProptestConfig {
        cases: proptest_config().cases.min(2000),
        ..proptest_config()
    });
    let result = runner.run(&strategy, |(row, column, by)| {
        let cells = members(&lines[row], Format::Csv);
        let mut changed = lines.clone();
        changed[row] = splice(&lines[row], cells[column], by.as_bytes());
        let bytes = changed.concat();
        let path = run.file("recording.csv", &bytes);
        let outcome = no_panic(&bytes, || read_recording(&path, 100))?;
        let line = row + 1;
        match outcome {
            Err(msg) => prop_assert_eq!(names_recording_line(&msg, &path), Some(line), "{}", msg),
            Ok(_) => prop_assert!(false, "column {} = {:?} on line {} was accepted", column, by, line),
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
}

#[test]
fn alarm_journals() {
    let run = Run::new("journal");
    let base = journal();
    run.cases(Format::JsonLines, &[base], |bytes| {
        let path = run.file("alarms.jsonl", bytes);
        let outcome = no_panic(bytes, || match springwatch_alarm::journal::read(&path) {
            Ok(contents) => {
                let lines = bytes.split(|b| *b == b'\n').count();
                let sane = if contents.entries.len() > lines {
                    Err(format!("{} entries from {lines} lines", contents.entries.len()))
                } else if let Some(t) = contents
                    .torn
                    .filter(|t| t.line == 0 || t.offset + t.bytes != bytes.len() as u64)
                {
                    Err(format!("torn tail {t:?} of a file of {} bytes", bytes.len()))
                } else {
                    sane_debug("journal", &contents.entries)
                };
                Ok(sane)
            }
            Err(e) => Err(error_chain(&e)),
        })?;
        run.judge(bytes, outcome, |msg| {
            number_follows(msg, "line ") && number_follows(msg, "byte ")
        })
    });
}
