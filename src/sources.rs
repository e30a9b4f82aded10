//! Frame sources commissioning can go through twice (the fit, then the reference run): a
//! recording on disk, or a scenario simulated afresh each time (deterministic for its seed).

use std::path::{Path, PathBuf};

use springwatch_estimator::commission::{CommissionError, FrameSource};
use springwatch_model::ScreenParams;
use springwatch_producer::recording::RecordingReader;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;

/// A CSV recording (`springwatch record`), optionally only its first `until_s` of stream time.
pub struct RecordingSource {
    pub path: PathBuf,
    pub until_s: Option<f64>,
}

impl FrameSource for RecordingSource {
    fn replay(
        &mut self,
        f: &mut dyn FnMut(&SensorFrame) -> Result<(), CommissionError>,
    ) -> Result<(), CommissionError> {
        let src = |e: springwatch_producer::recording::RecordingError| CommissionError::Source(e.to_string());
        let mut r = RecordingReader::open(&self.path).map_err(src)?;
        let mut frame = SensorFrame::boxed_zeroed();
        let mut first: Option<f64> = None;
        while r.read_frame(&mut frame).map_err(src)? {
            let t0 = *first.get_or_insert(frame.t0_s);
            if self.until_s.is_some_and(|u| frame.t0_s - t0 >= u) {
                break;
            }
            f(&frame)?;
        }
        Ok(())
    }

    fn describe(&self) -> String {
        match self.until_s {
            Some(u) => format!("recording {} (first {u} s)", self.path.display()),
            None => format!("recording {}", self.path.display()),
        }
    }
}

/// The first `until_s` of a scenario, simulated (what `evaluate --commission-first` uses).
pub struct SimSource<'a> {
    pub screen: &'a ScreenParams,
    pub scenario: &'a Scenario,
    pub until_s: f64,
}

impl FrameSource for SimSource<'_> {
    fn replay(
        &mut self,
        f: &mut dyn FnMut(&SensorFrame) -> Result<(), CommissionError>,
    ) -> Result<(), CommissionError> {
        let mut sim = PlantSim::new(self.screen, self.scenario).map_err(|e| CommissionError::Source(e.to_string()))?;
        let mut frame = SensorFrame::boxed_zeroed();
        while sim
            .fill_frame(&mut frame)
            .map_err(|e| CommissionError::Source(e.to_string()))?
            .is_some()
        {
            if frame.t0_s >= self.until_s {
                break;
            }
            f(&frame)?;
        }
        Ok(())
    }

    fn describe(&self) -> String {
        format!("scenario {} (first {} s, simulated)", self.scenario.name, self.until_s)
    }
}

/// The recording path of a `--live` commissioning kept beside the baseline.
pub fn live_recording_path(out: &Path) -> PathBuf {
    out.with_extension("recording.csv")
}
