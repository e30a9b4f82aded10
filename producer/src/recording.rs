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
        let mut header = format!(
            "# springwatch recording, format {FORMAT_VERSION}: one row per sample (configs/README.md, \"Recordings\")\n# screen = {screen}\nframe_seq,frame_flags,sample_index,t_s"
        );
        for c in CHANNEL_NAMES {
            let _ = write!(header, ",a_{c}_m_s2");
        }
        header.push_str(",tach_angle_rad,tach_speed_rad_s,sample_rate_hz,dropout_mask,overrange_mask\n");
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

/// One parsed row: the line and the byte ranges of its fields (no allocation per row).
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
            line.clear();
            let n = r.reader.read_line(&mut line).map_err(|source| RecordingError::Io {
                path: r.path.clone(),
                source,
            })?;
            r.line_no += 1;
            if n == 0 {
                return Err(r.err(r.line_no, "no column header: not a springwatch recording"));
            }
            if let Some(c) = line.strip_prefix('#') {
                if let Some(v) = c.trim().strip_prefix("screen =") {
                    r.screen = Some(v.trim().to_string());
                }
                continue;
            }
            if !line.starts_with("frame_seq,") || line.trim_end().split(',').count() != COLUMNS {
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

    /// Reads the next data row into `self.row`; false at the end.
    fn next_row(&mut self) -> Result<bool, RecordingError> {
        if let Some(p) = self.pending.take() {
            self.spare = std::mem::replace(&mut self.row, p);
            return Ok(true);
        }
        loop {
            self.row.buf.clear();
            let n = self
                .reader
                .read_line(&mut self.row.buf)
                .map_err(|source| RecordingError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(false);
            }
            self.line_no += 1;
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

    /// Reads the next frame into `f`; false at the end of the recording.
    pub fn read_frame(&mut self, f: &mut SensorFrame) -> Result<bool, RecordingError> {
        if !self.next_row()? {
            return Ok(false);
        }
        let seq: u64 = self.num(0, "frame_seq")?;
        f.version = SENSOR_FRAME_VERSION;
        f.seq = seq;
        f.flags = self.num(1, "frame_flags")?;
        f.first_sample_index = self.num(2, "sample_index")?;
        f.t0_s = self.num(3, "t_s")?;
        f.sample_rate_hz = self.num(4 + CHANNELS + 2, "sample_rate_hz")?;
        let dropout: u32 = self.num(4 + CHANNELS + 3, "dropout_mask")?;
        let overrange: u32 = self.num(4 + CHANNELS + 4, "overrange_mask")?;
        for c in 0..CHANNELS {
            let mut q = 0;
            if dropout & (1 << c) != 0 {
                q |= quality::DROPOUT;
            }
            if overrange & (1 << c) != 0 {
                q |= quality::OVERRANGE;
            }
            f.channel_quality[c] = q;
        }
        let mut n = 0usize;
        loop {
            if n >= MAX_FRAME_LEN {
                return Err(self.err(
                    self.row.line_no,
                    &format!("frame {seq} has more than {MAX_FRAME_LEN} samples"),
                ));
            }
            for c in 0..CHANNELS {
                f.accel_m_s2[n][c] = self.num(4 + c, CHANNEL_NAMES[c])?;
            }
            f.tach_angle_rad[n] = self.num(4 + CHANNELS, "tach_angle_rad")?;
            f.tach_speed_rad_s[n] = self.num(4 + CHANNELS + 1, "tach_speed_rad_s")?;
            n += 1;
            if !self.next_row()? {
                break;
            }
            let next_seq: u64 = self.num(0, "frame_seq")?;
            if next_seq != seq {
                // Keep the row for the next frame.
                let row = std::mem::replace(&mut self.row, std::mem::replace(&mut self.spare, Row::new()));
                self.pending = Some(row);
                break;
            }
        }
        f.frame_len = n as u32;
        let line = self.row.line_no;
        f.validate().map_err(|e| self.err(line, &format!("frame {seq}: {e}")))?;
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
}
