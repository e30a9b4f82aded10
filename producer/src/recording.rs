//! Recordings: sensor frames as CSV, one row per sample, so that a plant engineer can open them in
//! any tool, and exact: every number is written in the shortest form that reads back to the same
//! bits, so a replayed frame is identical to the recorded one. The format is documented in
//! `configs/README.md` ("Recordings").

use std::fmt::Write as _;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use springwatch_wire::frame::{CHANNELS, MAX_FRAME_LEN, SENSOR_FRAME_VERSION, SensorFrame, quality};

pub const FORMAT_VERSION: u32 = 1;

const CHANNEL_NAMES: [&str; CHANNELS] = ["1x", "1y", "1z", "2x", "2y", "2z", "3x", "3y", "3z", "4x", "4y", "4z"];

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Format { path: String, line: usize, message: String },
}

/// Writes frames to a CSV recording.
pub struct RecordingWriter {
    out: BufWriter<std::fs::File>,
    path: String,
    row: String,
    frames: u64,
}

impl RecordingWriter {
    pub fn create(path: &Path, screen: &str) -> Result<RecordingWriter, RecordingError> {
        let p = path.display().to_string();
        let io = |source| RecordingError::Io {
            path: p.clone(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        let header = format!(
            "# springwatch recording, format {FORMAT_VERSION}: one row per sample (configs/README.md, \"Recordings\")\n# screen = {screen}\n{}\n",
            column_names().collect::<Vec<_>>().join(",")
        );
        out.write_all(header.as_bytes()).map_err(io)?;
        Ok(RecordingWriter {
            out,
            path: p,
            row: String::with_capacity(512),
            frames: 0,
        })
    }

    pub fn frames(&self) -> u64 {
        self.frames
    }

    pub fn write_frame(&mut self, f: &SensorFrame) -> Result<(), RecordingError> {
        let mut dropout = 0u32;
        let mut overrange = 0u32;
        for c in 0..CHANNELS {
            if f.channel_quality[c] & quality::DROPOUT != 0 {
                dropout |= 1 << c;
            }
            if f.channel_quality[c] & quality::OVERRANGE != 0 {
                overrange |= 1 << c;
            }
        }
        for i in 0..f.len() {
            self.row.clear();
            let idx = f.first_sample_index + i as u64;
            // The first row's time is the frame's t0; the others follow from the index.
            let t = if i == 0 {
                f.t0_s
            } else {
                f.t0_s + i as f64 / f.sample_rate_hz
            };
            let _ = write!(self.row, "{},{},{},{}", f.seq, f.flags, idx, t);
            for c in 0..CHANNELS {
                let _ = write!(self.row, ",{}", f.accel_m_s2[i][c]);
            }
            let _ = writeln!(
                self.row,
                ",{},{},{},{},{}",
                f.tach_angle_rad[i], f.tach_speed_rad_s[i], f.sample_rate_hz, dropout, overrange
            );
            self.out
                .write_all(self.row.as_bytes())
                .map_err(|source| RecordingError::Io {
                    path: self.path.clone(),
                    source,
                })?;
        }
        self.frames += 1;
        Ok(())
    }

    pub fn finish(mut self) -> Result<u64, RecordingError> {
        self.out.flush().map_err(|source| RecordingError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.frames)
    }
}

/// One row read: its line and the byte ranges of its fields (no allocation per row).
#[derive(Debug, Clone)]
struct Row {
    line_no: usize,
    buf: String,
    fields: [(usize, usize); COLUMNS],
}

impl Row {
    fn new() -> Row {
        Row {
            line_no: 0,
            buf: String::with_capacity(512),
            fields: [(0, 0); COLUMNS],
        }
    }

    fn field(&self, i: usize) -> &str {
        let (a, b) = self.fields[i];
        self.buf[a..b].trim()
    }
}

/// Every field of one row, parsed.
#[derive(Debug, Clone, Copy)]
struct Sample {
    seq: u64,
    flags: u32,
    index: u64,
    t_s: f64,
    accel_m_s2: [f32; CHANNELS],
    tach_angle_rad: f64,
    tach_speed_rad_s: f32,
    sample_rate_hz: f64,
    dropout: u32,
    overrange: u32,
}

/// Reads a recording back, frame by frame. Allocation-free per row after the first.
pub struct RecordingReader {
    reader: BufReader<std::fs::File>,
    path: String,
    line_no: usize,
    row: Row,
    /// A row read ahead that belongs to the next frame.
    pending: Option<Row>,
    spare: Row,
    pub screen: Option<String>,
}

const COLUMNS: usize = 4 + CHANNELS + 5;

/// The header row's column names, in order.
fn column_names() -> impl Iterator<Item = String> {
    let front = ["frame_seq", "frame_flags", "sample_index", "t_s"].map(str::to_string);
    let back = [
        "tach_angle_rad",
        "tach_speed_rad_s",
        "sample_rate_hz",
        "dropout_mask",
        "overrange_mask",
    ]
    .map(str::to_string);
    front
        .into_iter()
        .chain(CHANNEL_NAMES.iter().map(|c| format!("a_{c}_m_s2")))
        .chain(back)
}

/// The quality masks have one bit per channel.
const MASK_LIMIT: u32 = 1 << CHANNELS;

impl RecordingReader {
    pub fn open(path: &Path) -> Result<RecordingReader, RecordingError> {
        let p = path.display().to_string();
        let file = std::fs::File::open(path).map_err(|source| RecordingError::Io {
            path: p.clone(),
            source,
        })?;
        let mut r = RecordingReader {
            reader: BufReader::with_capacity(1 << 20, file),
            path: p,
            line_no: 0,
            row: Row::new(),
            pending: None,
            spare: Row::new(),
            screen: None,
        };
        // Header: comment lines, then the column names.
        let mut line = String::new();
        loop {
            let n = r.read_line(&mut line)?;
            if n == 0 {
                return Err(r.err(r.line_no + 1, "no column header: not a springwatch recording"));
            }
            if let Some(c) = line.strip_prefix('#') {
                if let Some(v) = c.trim().strip_prefix("screen =") {
                    r.screen = Some(v.trim().to_string());
                }
                continue;
            }
            if !line.trim_end().split(',').map(str::trim).eq(column_names()) {
                return Err(r.err(
                    r.line_no,
                    "unexpected column header: not a springwatch recording of this format",
                ));
            }
            break;
        }
        Ok(r)
    }

    fn err(&self, line: usize, message: &str) -> RecordingError {
        RecordingError::Format {
            path: self.path.clone(),
            line,
            message: message.to_string(),
        }
    }

    /// Reads the next line into `buf` (reusing its allocation) and counts it; 0 at the end.
    /// Bytes that are not UTF-8 are an error naming the line.
    fn read_line(&mut self, buf: &mut String) -> Result<usize, RecordingError> {
        let mut bytes = std::mem::take(buf).into_bytes();
        bytes.clear();
        let n = self
            .reader
            .read_until(b'\n', &mut bytes)
            .map_err(|source| RecordingError::Io {
                path: self.path.clone(),
                source,
            })?;
        if n > 0 {
            self.line_no += 1;
        }
        match String::from_utf8(bytes) {
            Ok(text) => {
                *buf = text;
                Ok(n)
            }
            Err(e) => {
                let at = e.utf8_error().valid_up_to();
                let mut bytes = e.into_bytes();
                bytes.clear();
                *buf = String::from_utf8(bytes).unwrap_or_default();
                Err(self.err(self.line_no, &format!("byte {} of the line is not UTF-8 text", at + 1)))
            }
        }
    }

    /// Reads the next data row into `self.row`; false at the end.
    fn next_row(&mut self) -> Result<bool, RecordingError> {
        if let Some(p) = self.pending.take() {
            self.spare = std::mem::replace(&mut self.row, p);
            return Ok(true);
        }
        loop {
            let mut buf = std::mem::take(&mut self.row.buf);
            let n = self.read_line(&mut buf);
            self.row.buf = buf;
            if n? == 0 {
                return Ok(false);
            }
            let t = self.row.buf.trim_end();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            let end = t.len();
            let mut k = 0;
            let mut start = 0;
            for (i, b) in self.row.buf.as_bytes()[..end].iter().enumerate() {
                if *b == b',' {
                    if k < COLUMNS {
                        self.row.fields[k] = (start, i);
                    }
                    k += 1;
                    start = i + 1;
                }
            }
            if k < COLUMNS {
                self.row.fields[k] = (start, end);
            }
            k += 1;
            if k != COLUMNS {
                return Err(self.err(self.line_no, &format!("{k} columns, expected {COLUMNS}")));
            }
            self.row.line_no = self.line_no;
            return Ok(true);
        }
    }

    fn num<T: std::str::FromStr>(&self, i: usize, what: &str) -> Result<T, RecordingError> {
        let s = self.row.field(i);
        s.parse::<T>()
            .map_err(|_| self.err(self.row.line_no, &format!("{what} `{s}` is not a valid number")))
    }

    /// Every field of `self.row`: a row is used whole or refused, never read in part.
    fn sample(&self) -> Result<Sample, RecordingError> {
        let mut accel_m_s2 = [0.0; CHANNELS];
        for c in 0..CHANNELS {
            accel_m_s2[c] = self.num(4 + c, CHANNEL_NAMES[c])?;
        }
        let s = Sample {
            seq: self.num(0, "frame_seq")?,
            flags: self.num(1, "frame_flags")?,
            index: self.num(2, "sample_index")?,
            t_s: self.num(3, "t_s")?,
            accel_m_s2,
            tach_angle_rad: self.num(4 + CHANNELS, "tach_angle_rad")?,
            tach_speed_rad_s: self.num(4 + CHANNELS + 1, "tach_speed_rad_s")?,
            sample_rate_hz: self.num(4 + CHANNELS + 2, "sample_rate_hz")?,
            dropout: self.num(4 + CHANNELS + 3, "dropout_mask")?,
            overrange: self.num(4 + CHANNELS + 4, "overrange_mask")?,
        };
        for (what, mask) in [("dropout_mask", s.dropout), ("overrange_mask", s.overrange)] {
            if mask >= MASK_LIMIT {
                return Err(self.err(
                    self.row.line_no,
                    &format!("{what} {mask} has bits above channel {CHANNELS}"),
                ));
            }
        }
        Ok(s)
    }

    /// Row `n` of the frame that `first` starts repeats its flags, rate and masks and continues
    /// its sample index and time.
    fn check_continues(&self, first: &Sample, s: &Sample, n: usize) -> Result<(), RecordingError> {
        let differs = |what: &str, value: &dyn std::fmt::Display, expected: &dyn std::fmt::Display| {
            Err(self.err(
                self.row.line_no,
                &format!("{what} {value}, but this frame's rows have {expected}"),
            ))
        };
        if s.flags != first.flags {
            return differs("frame_flags", &s.flags, &first.flags);
        }
        if s.sample_rate_hz.to_bits() != first.sample_rate_hz.to_bits() {
            return differs("sample_rate_hz", &s.sample_rate_hz, &first.sample_rate_hz);
        }
        if s.dropout != first.dropout {
            return differs("dropout_mask", &s.dropout, &first.dropout);
        }
        if s.overrange != first.overrange {
            return differs("overrange_mask", &s.overrange, &first.overrange);
        }
        let index = first.index.checked_add(n as u64);
        if Some(s.index) != index {
            return differs(
                "sample_index",
                &s.index,
                &format_args!("consecutive indices from {}", first.index),
            );
        }
        // As the writer computes it; half a sample period leaves room for a tool's rounding.
        let t = first.t_s + n as f64 / first.sample_rate_hz;
        let off_s = (s.t_s - t).abs();
        if off_s.is_nan() || off_s > 0.5 / first.sample_rate_hz {
            return differs("t_s", &s.t_s, &format_args!("one sample period apart (expected {t})"));
        }
        Ok(())
    }

    /// Reads the next frame into `f`; false at the end of the recording.
    pub fn read_frame(&mut self, f: &mut SensorFrame) -> Result<bool, RecordingError> {
        if !self.next_row()? {
            return Ok(false);
        }
        let first = self.sample()?;
        let first_line = self.row.line_no;
        let seq = first.seq;
        f.version = SENSOR_FRAME_VERSION;
        f.seq = seq;
        f.flags = first.flags;
        f.first_sample_index = first.index;
        f.t0_s = first.t_s;
        f.sample_rate_hz = first.sample_rate_hz;
        // The frame's rate and time, checked before the rows are read against them.
        f.frame_len = 1;
        f.validate()
            .map_err(|e| self.err(first_line, &format!("frame {seq}: {e}")))?;
        for c in 0..CHANNELS {
            let mut q = 0;
            if first.dropout & (1 << c) != 0 {
                q |= quality::DROPOUT;
            }
            if first.overrange & (1 << c) != 0 {
                q |= quality::OVERRANGE;
            }
            f.channel_quality[c] = q;
        }
        let mut n = 0usize;
        let mut s = first;
        loop {
            if n >= MAX_FRAME_LEN {
                return Err(self.err(
                    self.row.line_no,
                    &format!("frame {seq} has more than {MAX_FRAME_LEN} samples"),
                ));
            }
            if n > 0 {
                self.check_continues(&first, &s, n)?;
            }
            f.accel_m_s2[n] = s.accel_m_s2;
            f.tach_angle_rad[n] = s.tach_angle_rad;
            f.tach_speed_rad_s[n] = s.tach_speed_rad_s;
            n += 1;
            if !self.next_row()? {
                break;
            }
            s = self.sample()?;
            if s.seq != seq {
                // Keep the row for the next frame.
                let row = std::mem::replace(&mut self.row, std::mem::replace(&mut self.spare, Row::new()));
                self.pending = Some(row);
                break;
            }
        }
        f.frame_len = n as u32;
        f.validate()
            .map_err(|e| self.err(first_line, &format!("frame {seq}: {e}")))?;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("sw-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("r.csv");
        let mut frames = Vec::new();
        for k in 0..3u64 {
            let mut f = SensorFrame::boxed_zeroed();
            f.seq = k;
            f.frame_len = 5 + k as u32;
            f.sample_rate_hz = 10240.0;
            f.first_sample_index = k * 10;
            f.t0_s = f.first_sample_index as f64 / f.sample_rate_hz;
            f.flags = k as u32;
            for i in 0..f.len() {
                for c in 0..CHANNELS {
                    f.accel_m_s2[i][c] = (0.1 + i as f32 * 1.37 - c as f32 * 0.011).powi(3) / 7.0;
                }
                f.tach_angle_rad[i] = (i as f64 * 0.091).rem_euclid(std::f64::consts::TAU) + 1e-13;
                f.tach_speed_rad_s[i] = 93.12 - i as f32 * 1e-3;
            }
            if k == 1 {
                f.accel_m_s2[2][4] = f32::NAN;
                f.channel_quality[4] = quality::DROPOUT;
            }
            frames.push(f);
        }
        let mut w = RecordingWriter::create(&path, "test").expect("create");
        for f in &frames {
            w.write_frame(f).expect("write");
        }
        w.finish().expect("finish");
        let mut r = RecordingReader::open(&path).expect("open");
        assert_eq!(r.screen.as_deref(), Some("test"));
        let mut g = SensorFrame::boxed_zeroed();
        for f in &frames {
            assert!(r.read_frame(&mut g).expect("read"));
            assert_eq!(
                (g.seq, g.frame_len, g.first_sample_index, g.flags),
                (f.seq, f.frame_len, f.first_sample_index, f.flags)
            );
            assert_eq!(g.t0_s.to_bits(), f.t0_s.to_bits());
            assert_eq!(g.channel_quality, f.channel_quality);
            for i in 0..f.len() {
                for c in 0..CHANNELS {
                    let (a, b) = (g.accel_m_s2[i][c], f.accel_m_s2[i][c]);
                    assert!(
                        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                        "{i} {c}: {a} {b}"
                    );
                }
                assert_eq!(g.tach_angle_rad[i].to_bits(), f.tach_angle_rad[i].to_bits());
                assert_eq!(g.tach_speed_rad_s[i].to_bits(), f.tach_speed_rad_s[i].to_bits());
            }
        }
        assert!(!r.read_frame(&mut g).expect("end"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_torn_or_foreign_file_is_an_error_naming_the_line() {
        let dir = std::env::temp_dir().join(format!("sw-rec-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("bad.csv");
        std::fs::write(&path, "hello,world\n").expect("write");
        assert!(RecordingReader::open(&path).is_err());
        let mut w = RecordingWriter::create(&path, "t").expect("create");
        let mut f = SensorFrame::boxed_zeroed();
        f.frame_len = 2;
        f.sample_rate_hz = 100.0;
        w.write_frame(&f).expect("write");
        w.finish().expect("finish");
        let mut text = std::fs::read_to_string(&path).expect("read");
        text.push_str("0,0,2,0.02,1,2\n");
        std::fs::write(&path, text).expect("write");
        let mut r = RecordingReader::open(&path).expect("open");
        let mut g = SensorFrame::boxed_zeroed();
        let e = r.read_frame(&mut g).expect_err("torn row");
        assert!(
            e.to_string().contains(":6:") && e.to_string().contains("columns"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A recording of one frame of three samples (lines 4–6), then one of two (lines 7–8), as
    /// lines without their line ends.
    fn two_frames(dir: &Path) -> Vec<String> {
        let path = dir.join("two.csv");
        let mut w = RecordingWriter::create(&path, "t").expect("create");
        let mut f = SensorFrame::boxed_zeroed();
        for (seq, len) in [(7u64, 3u32), (8, 2)] {
            f.seq = seq;
            f.flags = 4;
            f.frame_len = len;
            f.sample_rate_hz = 1000.0;
            f.first_sample_index = 3 * (seq - 7);
            f.t0_s = f.first_sample_index as f64 / f.sample_rate_hz;
            w.write_frame(&f).expect("write");
        }
        w.finish().expect("finish");
        std::fs::read_to_string(&path)
            .expect("read")
            .lines()
            .map(str::to_string)
            .collect()
    }

    /// Reads every frame of `lines` written to a file; the error, if any.
    fn read_all(dir: &Path, lines: &[String]) -> Result<usize, RecordingError> {
        let path = dir.join("edited.csv");
        std::fs::write(&path, lines.join("\n") + "\n").expect("write");
        let mut r = RecordingReader::open(&path)?;
        let mut g = SensorFrame::boxed_zeroed();
        let mut frames = 0;
        while r.read_frame(&mut g)? {
            frames += 1;
        }
        Ok(frames)
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("sw-rec-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        dir
    }

    fn with_cell(lines: &[String], line: usize, column: usize, value: &str) -> Vec<String> {
        let mut out = lines.to_vec();
        let mut cells: Vec<&str> = lines[line - 1].split(',').collect();
        cells[column] = value;
        out[line - 1] = cells.join(",");
        out
    }

    fn assert_refused_at(result: Result<usize, RecordingError>, line: usize, what: &str) {
        match result {
            Ok(frames) => panic!("{what}: accepted ({frames} frames)"),
            Err(RecordingError::Format { line: l, message, .. }) => assert_eq!(l, line, "{what}: {message}"),
            Err(e) => panic!("{what}: {e} does not name line {line}"),
        }
    }

    #[test]
    fn every_cell_of_every_row_is_parsed_and_a_bad_one_named_by_its_line() {
        let dir = scratch("cells");
        let lines = two_frames(&dir);
        assert_eq!(read_all(&dir, &lines).expect("valid"), 2);
        for line in 4..=8 {
            for column in 0..COLUMNS {
                for bad in ["x", "", "1.0.0"] {
                    let what = format!("line {line} column {column} = {bad:?}");
                    assert_refused_at(read_all(&dir, &with_cell(&lines, line, column, bad)), line, &what);
                }
            }
            let mut junk = lines.clone();
            junk[line - 1].push_str(",junk");
            assert_refused_at(read_all(&dir, &junk), line, &format!("junk column on line {line}"));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_rows_of_a_frame_agree_on_its_flags_rate_masks_and_samples() {
        let dir = scratch("agree");
        let lines = two_frames(&dir);
        // Columns: frame_flags 1, sample_index 2, t_s 3, sample_rate_hz 18, masks 19 and 20.
        for (column, value) in [(1, "5"), (2, "7"), (3, "1.5"), (18, "2000"), (19, "1"), (20, "8")] {
            let what = format!("line 6 column {column} = {value}");
            assert_refused_at(read_all(&dir, &with_cell(&lines, 6, column, value)), 6, &what);
        }
        // A mask bit for a channel that does not exist.
        let what = "dropout mask of channel 13";
        assert_refused_at(read_all(&dir, &with_cell(&lines, 4, 19, "4096")), 4, what);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_invalid_frame_is_named_by_its_first_line() {
        let dir = scratch("frame");
        let lines = two_frames(&dir);
        let mut slow = lines.clone();
        for line in 4..=6 {
            slow = with_cell(&slow, line, 18, "5");
        }
        assert_refused_at(read_all(&dir, &slow), 4, "sample rate 5 Hz in the first frame");
        let mut late = lines.clone();
        for line in 7..=8 {
            late = with_cell(&late, line, 18, "5");
        }
        assert_refused_at(read_all(&dir, &late), 7, "sample rate 5 Hz in the second frame");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn comments_and_blank_lines_count_and_bytes_that_are_not_text_are_named_by_their_line() {
        let dir = scratch("utf8");
        let mut lines = two_frames(&dir);
        lines.insert(4, "# a note between rows".to_string());
        lines.insert(5, String::new());
        // The second row of the first frame is now line 7.
        assert_refused_at(
            read_all(&dir, &with_cell(&lines, 7, 9, "x")),
            7,
            "bad cell after a comment",
        );
        let path = dir.join("binary.csv");
        let mut bytes = (lines.join("\n") + "\n").into_bytes();
        let at = lines[..7].iter().map(|l| l.len() + 1).sum::<usize>() + 10;
        bytes[at] = 0xFF;
        std::fs::write(&path, &bytes).expect("write");
        let mut r = RecordingReader::open(&path).expect("open");
        let mut g = SensorFrame::boxed_zeroed();
        match r.read_frame(&mut g) {
            Err(RecordingError::Format { line, .. }) => assert_eq!(line, 8),
            other => panic!("invalid UTF-8 on line 8: {other:?}"),
        }
        let mut header = (lines.join("\n") + "\n").into_bytes();
        header[3] = 0xC3;
        std::fs::write(&path, &header).expect("write");
        match RecordingReader::open(&path) {
            Err(RecordingError::Format { line, .. }) => assert_eq!(line, 1),
            Err(e) => panic!("invalid UTF-8 on line 1: {e}"),
            Ok(_) => panic!("invalid UTF-8 on line 1 accepted"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
