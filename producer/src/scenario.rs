//! Scenario files: the operating cycle, spring failures, load changes, ambient forcing, sensor
//! noise and faults, and the plant's deviations from the nominal model (`configs/README.md`).

use std::path::Path;

use serde::Deserialize;
use springwatch_model::config::{self, Checker, ConfigError};
use springwatch_model::{CHANNELS, ChannelId, SpringId};
use springwatch_wire::MAX_FRAME_LEN;

use crate::impacts::{ExciterOrder, Impacts};

/// What the exciter does during one phase of the operating cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhaseKind {
    /// Speed ramps linearly from where it is to the rated speed; force ∝ Ω², phase ∫Ω dt.
    RunUp,
    /// Rated speed.
    Steady,
    /// Speed ramps linearly to zero.
    CoastDown,
    /// Exciter off.
    Stopped,
}

impl PhaseKind {
    /// The wire code (`OperatingPhase` in the estimate message uses the same numbers).
    pub fn code(self) -> u32 {
        match self {
            PhaseKind::Stopped => 0,
            PhaseKind::RunUp => 1,
            PhaseKind::Steady => 2,
            PhaseKind::CoastDown => 3,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Phase {
    pub kind: PhaseKind,
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpringChangeFile {
    spring: String,
    at_s: f64,
    factor: f64,
    #[serde(default)]
    ramp_s: f64,
}

/// A spring loses (or regains) stiffness: new stiffness = factor × nominal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringChange {
    pub spring: SpringId,
    pub at_s: f64,
    pub factor: f64,
    /// 0: a break (step); > 0: linear from the value at `at_s` over this long.
    pub ramp_s: f64,
}

/// Material on the deck changes: a point mass at the centre of mass (m changes, J does not).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadChange {
    pub at_s: f64,
    pub delta_kg: f64,
}

/// Broadband random forcing (material impacts): white, rms per sample.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ambient {
    /// On each of x, y, z, N.
    pub force_rms_n: f64,
    /// On each of γ, φ, θ, N·m.
    pub moment_rms_n_m: f64,
}

impl Default for Ambient {
    fn default() -> Self {
        Ambient {
            force_rms_n: 2000.0,
            moment_rms_n_m: 500.0,
        }
    }
}

/// How a sensor fails.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// Output × value.
    Gain,
    /// Output + value, m/s².
    Bias,
    /// Output frozen at its value when the fault starts.
    Stuck,
    /// No output: NaN samples, flagged DROPOUT by the acquisition.
    Dropout,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorFaultFile {
    channel: String,
    at_s: f64,
    kind: FaultKind,
    #[serde(default)]
    value: Option<f64>,
    #[serde(default)]
    duration_s: Option<f64>,
}

/// One sensor fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFault {
    pub channel: ChannelId,
    pub at_s: f64,
    pub kind: FaultKind,
    /// Gain factor or bias (m/s²); unused for stuck and dropout.
    pub value: f64,
    /// How long it lasts; None = to the end.
    pub duration_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SensorsFile {
    noise_density_g_per_sqrt_hz: f64,
    fault: Vec<SensorFaultFile>,
}

impl Default for SensorsFile {
    fn default() -> Self {
        SensorsFile {
            noise_density_g_per_sqrt_hz: 1.0e-4,
            fault: Vec::new(),
        }
    }
}

/// Per-channel sensor gains: a table of twelve, or drawn from the seed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct PlantFile {
    force_factor: f64,
    damping_factor: f64,
    inertia_factor: InertiaFactor,
    tach_phase_deg: f64,
    sensor_gain: Option<Vec<f64>>,
    sensor_gain_sigma: f64,
    sensor_misalignment_deg: f64,
}

impl Default for PlantFile {
    fn default() -> Self {
        PlantFile {
            force_factor: 1.0,
            damping_factor: 1.0,
            inertia_factor: InertiaFactor::All(1.0),
            tach_phase_deg: 0.0,
            sensor_gain: None,
            sensor_gain_sigma: 0.0,
            sensor_misalignment_deg: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
enum InertiaFactor {
    All(f64),
    PerAxis(#[serde(deserialize_with = "springwatch_model::config::exact")] [f64; 3]),
}

/// The real plant's deviations from the nominal model: the truth the estimator is not told.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// True exciter force = factor × nominal.
    pub force_factor: f64,
    /// True Rayleigh a and b = factor × nominal.
    pub damping_factor: f64,
    /// True Jx, Jy, Jz = factor × nominal.
    pub inertia_factor: [f64; 3],
    /// The tachometer reads the exciter phase plus this, degrees.
    pub tach_phase_deg: f64,
    /// Explicit per-channel gains; None = drawn from `sensor_gain_sigma` and the seed.
    pub sensor_gain: Option<[f64; CHANNELS]>,
    /// 1σ of the random gain errors (relative) when no table is given.
    pub sensor_gain_sigma: f64,
    /// Each accelerometer rotated by a random small angle of about this size, degrees.
    pub sensor_misalignment_deg: f64,
}

impl Plant {
    pub fn is_nominal(&self) -> bool {
        self.force_factor == 1.0
            && self.damping_factor == 1.0
            && self.inertia_factor == [1.0; 3]
            && self.tach_phase_deg == 0.0
            && self.sensor_gain.is_none_or(|g| g.iter().all(|&x| x == 1.0))
            && self.sensor_gain_sigma == 0.0
            && self.sensor_misalignment_deg == 0.0
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScenarioFile {
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    description: Option<String>,
    /// Screen file this scenario is meant for, relative to the scenario file.
    #[serde(default)]
    screen: Option<std::path::PathBuf>,
    seed: u64,
    #[serde(default = "default_rate")]
    sample_rate_hz: f64,
    #[serde(default = "default_frame_len")]
    frame_len: u32,
    phase: Vec<Phase>,
    #[serde(default)]
    spring_change: Vec<SpringChangeFile>,
    #[serde(default)]
    load_change: Vec<LoadChange>,
    #[serde(default)]
    ambient: Ambient,
    /// Material impacts on the deck (`crate::impacts`); none unless the section is given.
    #[serde(default)]
    impacts: Option<Impacts>,
    #[serde(default)]
    exciter_order: Vec<ExciterOrder>,
    #[serde(default)]
    sensors: SensorsFile,
    #[serde(default)]
    plant: PlantFile,
}

fn default_rate() -> f64 {
    10240.0
}

fn default_frame_len() -> u32 {
    256
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// The screen file the scenario names (resolved against the scenario's directory).
    pub screen: Option<std::path::PathBuf>,
    pub seed: u64,
    pub sample_rate_hz: f64,
    pub frame_len: usize,
    pub phases: Vec<Phase>,
    /// Sorted by time.
    pub spring_changes: Vec<SpringChange>,
    /// Sorted by time.
    pub load_changes: Vec<LoadChange>,
    pub ambient: Ambient,
    pub impacts: Option<Impacts>,
    pub exciter_orders: Vec<ExciterOrder>,
    pub noise_density_g_per_sqrt_hz: f64,
    /// Sorted by time.
    pub sensor_faults: Vec<SensorFault>,
    pub plant: Plant,
}

/// The embedded demo scenario (`configs/scenarios/demo.toml`).
pub const DEMO_TOML: &str = include_str!("../../configs/scenarios/demo.toml");

/// Largest ambient forcing accepted, rms N (and N·m): some fifty times the paper's exciter force.
const MAX_AMBIENT: f64 = 1.0e8;

/// Longest scenario accepted, s (a week of data; keeps sample counts far from overflow).
const MAX_DURATION_S: f64 = 7.0 * 86400.0;

impl Scenario {
    pub fn load(path: &Path) -> Result<Scenario, ConfigError> {
        let origin = path.display().to_string();
        let file: ScenarioFile = config::load_toml(path)?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "scenario".into());
        let mut sc = Self::from_file(file, &origin, stem)?;
        if let (Some(rel), Some(dir)) = (sc.screen.take(), path.parent()) {
            sc.screen = Some(dir.join(rel));
        }
        Ok(sc)
    }

    /// The embedded demo: healthy, then k1y breaks.
    pub fn demo() -> Result<Scenario, ConfigError> {
        Self::from_toml_str(DEMO_TOML, "configs/scenarios/demo.toml (embedded)")
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ConfigError> {
        let file: ScenarioFile = config::parse_toml(text, origin)?;
        Self::from_file(file, origin, "scenario".into())
    }

    /// Total length of the operating cycle, s.
    pub fn duration_s(&self) -> f64 {
        self.phases.iter().map(|p| p.duration_s).sum()
    }

    /// Total number of samples the scenario produces.
    pub fn total_samples(&self) -> u64 {
        (self.duration_s() * self.sample_rate_hz).round() as u64
    }

    /// Validates every key (all errors at once, in file order) and builds the scenario.
    fn from_file(f: ScenarioFile, origin: &str, fallback_name: String) -> Result<Scenario, ConfigError> {
        let mut c = Checker::new();
        check_stream_and_phases(&mut c, &f);
        let spring_changes = spring_changes(&mut c, &f.spring_change);
        for (i, l) in f.load_change.iter().enumerate() {
            c.within(format!("load_change[{i}].at_s"), l.at_s, 0.0, MAX_DURATION_S, "s");
            c.within(format!("load_change[{i}].delta_kg"), l.delta_kg, -1.0e6, 1.0e6, "kg");
        }
        let mut load_changes = f.load_change.clone();
        load_changes.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        // The running sum may go negative: the screen file's mass may include a nominal bed of
        // material, and the deck can carry less than that. The simulation checks that the
        // total mass stays physical (it knows the screen).
        // Bounded: a huge random force overflows the simulated accelerations.
        c.within("ambient.force_rms_n", f.ambient.force_rms_n, 0.0, MAX_AMBIENT, "N");
        c.within(
            "ambient.moment_rms_n_m",
            f.ambient.moment_rms_n_m,
            0.0,
            MAX_AMBIENT,
            "N·m",
        );
        if let Some(impacts) = &f.impacts {
            impacts.check(&mut c);
        }
        for (i, o) in f.exciter_order.iter().enumerate() {
            o.check(i, &mut c);
            if f.exciter_order[..i].iter().any(|p| p.order == o.order) {
                c.fail(format!("exciter_order[{i}].order"), "each order once", o.order);
            }
        }
        if f.exciter_order.len() > 8 {
            c.fail("exciter_order", "at most 8 orders", f.exciter_order.len());
        }
        c.within(
            "sensors.noise_density_g_per_sqrt_hz",
            f.sensors.noise_density_g_per_sqrt_hz,
            0.0,
            1.0,
            "g/√Hz",
        );
        let sensor_faults = sensor_faults(&mut c, &f.sensors.fault);
        let plant = plant(&mut c, &f.plant);
        let name = f.name.clone().unwrap_or(fallback_name);
        c.finish(origin)?;
        Ok(Scenario {
            name,
            description: f.description.unwrap_or_default(),
            screen: f.screen,
            seed: f.seed,
            sample_rate_hz: f.sample_rate_hz,
            frame_len: f.frame_len as usize,
            phases: f.phase,
            spring_changes,
            load_changes,
            ambient: f.ambient,
            impacts: f.impacts,
            exciter_orders: f.exciter_order,
            noise_density_g_per_sqrt_hz: f.sensors.noise_density_g_per_sqrt_hz,
            sensor_faults,
            plant,
        })
    }
}

/// The stream's sample rate and frame length, and the operating cycle's phases.
fn check_stream_and_phases(c: &mut Checker, f: &ScenarioFile) {
    c.within(
        "sample_rate_hz",
        f.sample_rate_hz,
        springwatch_wire::frame::MIN_SAMPLE_RATE_HZ,
        springwatch_wire::frame::MAX_SAMPLE_RATE_HZ,
        "Hz",
    );
    if f.frame_len == 0 || f.frame_len as usize > MAX_FRAME_LEN {
        c.fail(
            "frame_len",
            format!("an integer in 1..={MAX_FRAME_LEN} (samples)"),
            f.frame_len,
        );
    }
    if f.phase.is_empty() {
        c.fail("phase", "at least one [[phase]] table", "none");
    }
    for (i, p) in f.phase.iter().enumerate() {
        c.within(format!("phase[{i}].duration_s"), p.duration_s, 0.0, MAX_DURATION_S, "s");
    }
    let duration: f64 = f.phase.iter().map(|p| p.duration_s).sum();
    if duration.is_finite() && duration <= 0.0 {
        c.fail("phase", "phases whose durations add up to more than 0 s", duration);
    } else if duration.is_finite() && f.sample_rate_hz.is_finite() && (duration * f.sample_rate_hz).round() < 1.0 {
        c.fail(
            "phase",
            "phases that add up to at least one sample (duration × sample_rate_hz ≥ 1)",
            duration,
        );
    }
    if duration.is_finite() && duration > MAX_DURATION_S {
        c.fail("phase", format!("a total duration <= {MAX_DURATION_S} s"), duration);
    }
}

/// `[[spring_change]]`: the valid ones, sorted by time.
fn spring_changes(c: &mut Checker, changes: &[SpringChangeFile]) -> Vec<SpringChange> {
    let mut spring_changes = Vec::new();
    for (i, s) in changes.iter().enumerate() {
        let spring = match s.spring.parse::<SpringId>() {
            Ok(id) => Some(id),
            Err(e) => {
                c.fail(format!("spring_change[{i}].spring"), "one of k1x..k4z", e.given);
                None
            }
        };
        c.within(format!("spring_change[{i}].at_s"), s.at_s, 0.0, MAX_DURATION_S, "s");
        c.within(
            format!("spring_change[{i}].factor"),
            s.factor,
            0.0,
            2.0,
            "fraction of nominal",
        );
        c.within(format!("spring_change[{i}].ramp_s"), s.ramp_s, 0.0, MAX_DURATION_S, "s");
        if let Some(spring) = spring {
            spring_changes.push(SpringChange {
                spring,
                at_s: s.at_s,
                factor: s.factor,
                ramp_s: s.ramp_s,
            });
        }
    }
    spring_changes.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    spring_changes
}

/// `[[sensors.fault]]`: the valid ones, sorted by time.
fn sensor_faults(c: &mut Checker, faults: &[SensorFaultFile]) -> Vec<SensorFault> {
    let mut sensor_faults = Vec::new();
    for (i, s) in faults.iter().enumerate() {
        let key = |k: &str| format!("sensors.fault[{i}].{k}");
        let channel = match s.channel.parse::<ChannelId>() {
            Ok(ch) => Some(ch),
            Err(e) => {
                c.fail(key("channel"), "one of 1x..4z (support, axis)", e.given);
                None
            }
        };
        c.within(key("at_s"), s.at_s, 0.0, MAX_DURATION_S, "s");
        let value = match (s.kind, s.value) {
            (FaultKind::Gain, Some(v)) => {
                c.within(key("value"), v, 0.0, 100.0, "gain factor");
                v
            }
            (FaultKind::Bias, Some(v)) => {
                c.within(key("value"), v, -1.0e4, 1.0e4, "m/s²");
                v
            }
            (FaultKind::Gain | FaultKind::Bias, None) => {
                c.fail(key("value"), "a number (gain factor, or bias in m/s²)", "missing");
                0.0
            }
            (FaultKind::Stuck | FaultKind::Dropout, v) => {
                // Unused, but kept in the scenario: a number like any other.
                if let Some(v) = v {
                    c.finite(key("value"), v, "unused for stuck and dropout");
                }
                v.unwrap_or(0.0)
            }
        };
        if let Some(d) = s.duration_s {
            c.within(key("duration_s"), d, 0.0, MAX_DURATION_S, "s");
        }
        if let Some(channel) = channel {
            sensor_faults.push(SensorFault {
                channel,
                at_s: s.at_s,
                kind: s.kind,
                value,
                duration_s: s.duration_s,
            });
        }
    }
    sensor_faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    sensor_faults
}

/// `[plant]`: how the simulated plant departs from its screen file.
fn plant(c: &mut Checker, p: &PlantFile) -> Plant {
    c.within("plant.force_factor", p.force_factor, 0.5, 1.5, "factor of nominal");
    c.within("plant.damping_factor", p.damping_factor, 0.0, 10.0, "factor of nominal");
    let inertia_factor = match p.inertia_factor {
        InertiaFactor::All(x) => [x; 3],
        InertiaFactor::PerAxis(a) => a,
    };
    for (a, x) in inertia_factor.iter().enumerate() {
        c.within(format!("plant.inertia_factor[{a}]"), *x, 0.5, 1.5, "factor of nominal");
    }
    c.within("plant.tach_phase_deg", p.tach_phase_deg, -180.0, 180.0, "degrees");
    let sensor_gain = match &p.sensor_gain {
        None => None,
        Some(g) if g.len() != CHANNELS => {
            c.fail(
                "plant.sensor_gain",
                format!("{CHANNELS} gains, channel order 1x 1y 1z 2x … 4z"),
                format!("{} value(s)", g.len()),
            );
            None
        }
        Some(g) => {
            for (i, x) in g.iter().enumerate() {
                c.within(format!("plant.sensor_gain[{i}]"), *x, 0.5, 1.5, "gain factor");
            }
            let mut a = [1.0; CHANNELS];
            a.copy_from_slice(g);
            Some(a)
        }
    };
    c.within("plant.sensor_gain_sigma", p.sensor_gain_sigma, 0.0, 0.2, "relative");
    c.within(
        "plant.sensor_misalignment_deg",
        p.sensor_misalignment_deg,
        0.0,
        10.0,
        "degrees",
    );
    Plant {
        force_factor: p.force_factor,
        damping_factor: p.damping_factor,
        inertia_factor,
        tach_phase_deg: p.tach_phase_deg,
        sensor_gain,
        sensor_gain_sigma: p.sensor_gain_sigma,
        sensor_misalignment_deg: p.sensor_misalignment_deg,
    }
}
