//! The plant stand-in: the screen model driven through a scenario, measured by twelve imperfect
//! accelerometers and a tachometer, written frame by frame into a [`SensorFrame`].
//!
//! Deterministic for a given seed: ambient forcing, sensor noise and the plant's random
//! deviations come from separate ChaCha8 streams of the scenario's seed.

use nalgebra::{Matrix3, Rotation3, SMatrix, Unit, Vector3, Vector6};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::impacts::ImpactProcess;
use rand_distr::StandardNormal;
use springwatch_model::{
    CHANNELS, DOF, Newmark, NewmarkError, SPRINGS, SUPPORTS, ScreenModel, ScreenParams, StiffnessModel, System,
};
use springwatch_wire::SensorFrame;
use springwatch_wire::frame::{frame_flags, quality};

use crate::scenario::{FaultKind, PhaseKind, Scenario};

/// Standard gravity, m/s² per g.
pub const G0_M_S2: f64 = 9.80665;

/// The true plant at the end of a frame (what a test compares the estimator with).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSnapshot {
    pub seq: u64,
    pub t_end_s: f64,
    pub phase: PhaseKind,
    pub stiffness_n_per_m: [f64; SPRINGS],
    pub load_mass_kg: f64,
    pub speed_rad_s: f64,
    pub phase_rad: f64,
    pub displacement: [f64; DOF],
    pub velocity: [f64; DOF],
    pub acceleration: [f64; DOF],
}

/// Piecewise-linear stiffness history of one spring: (t_start, t_end, v_start, v_end) segments.
#[derive(Debug, Clone, Default)]
struct SpringHistory {
    segments: Vec<(f64, f64, f64, f64)>,
}

impl SpringHistory {
    fn value(&self, nominal: f64, t: f64) -> f64 {
        let mut v = nominal;
        for &(t0, t1, v0, v1) in &self.segments {
            if t < t0 {
                break;
            }
            v = if t >= t1 || t1 <= t0 {
                v1
            } else {
                v0 + (v1 - v0) * (t - t0) / (t1 - t0)
            };
        }
        v
    }
}

/// Exciter speed profile: one linear piece per phase.
#[derive(Debug, Clone, Copy)]
struct SpeedPiece {
    start_s: f64,
    end_s: f64,
    from_rad_s: f64,
    to_rad_s: f64,
    kind: PhaseKind,
}

/// Why a simulation could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("the screen's system matrices cannot be integrated: {0}")]
    Newmark(#[from] NewmarkError),
    #[error(
        "load_change: the material on the deck reaches {load_kg} kg at {at_s} s, which leaves the box {total_kg} kg; it must keep at least half the screen file's mass ({body_kg} kg)"
    )]
    LoadBelowHalfMass {
        load_kg: f64,
        at_s: f64,
        total_kg: f64,
        body_kg: f64,
    },
}

/// The simulated plant and its sensors.
pub struct PlantSim {
    scenario: Scenario,
    /// The true plant (the scenario's `[plant]` deviations applied).
    truth_model: ScreenModel,
    channel_map: SMatrix<f64, CHANNELS, DOF>,
    newmark: Newmark,
    dt_s: f64,
    sample: u64,
    total_samples: u64,
    seq: u64,
    speed_pieces: Vec<SpeedPiece>,
    speed_rad_s: f64,
    phase_rad: f64,
    springs: [SpringHistory; SPRINGS],
    nominal_k: [f64; SPRINGS],
    stiffness: [f64; SPRINGS],
    load_mass_kg: f64,
    force_now: Vector6<f64>,
    rng_ambient: ChaCha8Rng,
    rng_noise: ChaCha8Rng,
    /// Material impacts (their own random stream: a scenario without them is unchanged).
    impacts: Option<ImpactProcess>,
    rng_impacts: ChaCha8Rng,
    noise_rms_m_s2: f64,
    /// Sensor axes of each support's triad relative to the body axes (misalignment).
    sensor_rotation: [Matrix3<f64>; SUPPORTS],
    sensor_gain: [f64; CHANNELS],
    tach_offset_rad: f64,
    stuck_value: [f32; CHANNELS],
    stuck_latched: [bool; CHANNELS],
    /// Sample indices at which a break or a load step takes effect, sorted.
    event_samples: Vec<u64>,
    next_event: usize,
}

impl PlantSim {
    pub fn new(screen: &ScreenParams, scenario: &Scenario) -> Result<PlantSim, SimError> {
        let plant = scenario.plant;
        let mut truth_model = ScreenModel::new(screen);
        for (j, f) in truth_model.inertia_kg_m2.iter_mut().zip(plant.inertia_factor) {
            *j *= f;
        }
        truth_model.rayleigh_alpha *= plant.damping_factor;
        truth_model.rayleigh_beta *= plant.damping_factor;
        truth_model.exciter_static_moment_kg_m *= plant.force_factor;
        let dt_s = 1.0 / scenario.sample_rate_hz;
        let nominal_k = truth_model.nominal_stiffness_n_per_m;
        let mut load_kg = 0.0;
        for l in &scenario.load_changes {
            load_kg += l.delta_kg;
            let total_kg = truth_model.mass_kg + load_kg;
            if total_kg < 0.5 * truth_model.mass_kg {
                return Err(SimError::LoadBelowHalfMass {
                    load_kg,
                    at_s: l.at_s,
                    total_kg,
                    body_kg: truth_model.mass_kg,
                });
            }
        }

        let mut springs: [SpringHistory; SPRINGS] = Default::default();
        for ch in &scenario.spring_changes {
            let h = &mut springs[ch.spring.index()];
            let v0 = h.value(nominal_k[ch.spring.index()], ch.at_s);
            h.segments.push((
                ch.at_s,
                ch.at_s + ch.ramp_s,
                v0,
                ch.factor * nominal_k[ch.spring.index()],
            ));
        }

        let rated = truth_model.rated_speed_rad_s;
        let mut speed_pieces = Vec::with_capacity(scenario.phases.len());
        let (mut t, mut speed) = (0.0, 0.0);
        for p in &scenario.phases {
            let (from, to) = match p.kind {
                PhaseKind::RunUp => (speed, rated),
                PhaseKind::Steady => (rated, rated),
                PhaseKind::CoastDown => (speed, 0.0),
                PhaseKind::Stopped => (0.0, 0.0),
            };
            speed_pieces.push(SpeedPiece {
                start_s: t,
                end_s: t + p.duration_s,
                from_rad_s: from,
                to_rad_s: to,
                kind: p.kind,
            });
            t += p.duration_s;
            speed = to;
        }

        let seed = scenario.seed;
        let stream = |n: u64| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(n);
            r
        };
        let mut rng_plant = stream(3);
        let mut rng_impacts = stream(4);
        let impacts = scenario
            .impacts
            .map(|cfg| ImpactProcess::new(cfg, screen, dt_s, &mut rng_impacts));
        let sensor_gain = match plant.sensor_gain {
            Some(g) => g,
            None => std::array::from_fn(|_| 1.0 + plant.sensor_gain_sigma * rng_plant.sample::<f64, _>(StandardNormal)),
        };
        let sensor_rotation = std::array::from_fn(|_| {
            if plant.sensor_misalignment_deg == 0.0 {
                return Matrix3::identity();
            }
            let axis = Vector3::new(
                rng_plant.sample::<f64, _>(StandardNormal),
                rng_plant.sample::<f64, _>(StandardNormal),
                rng_plant.sample::<f64, _>(StandardNormal),
            );
            let axis = Unit::try_new(axis, 1e-12).unwrap_or(Vector3::x_axis());
            *Rotation3::from_axis_angle(&axis, plant.sensor_misalignment_deg.to_radians()).matrix()
        });

        let mut sim = PlantSim {
            channel_map: truth_model.channel_map(),
            newmark: Newmark::new(
                springwatch_model::system_of(
                    &truth_model,
                    StiffnessModel::Consistent,
                    &nominal_k,
                    truth_model.mass_kg,
                ),
                dt_s,
                &Vector6::zeros(),
            )?,
            truth_model,
            dt_s,
            sample: 0,
            total_samples: scenario.total_samples(),
            seq: 0,
            speed_rad_s: 0.0,
            phase_rad: 0.0,
            springs,
            nominal_k,
            stiffness: nominal_k,
            load_mass_kg: 0.0,
            force_now: Vector6::zeros(),
            rng_ambient: stream(1),
            rng_noise: stream(2),
            impacts,
            rng_impacts,
            noise_rms_m_s2: scenario.noise_density_g_per_sqrt_hz * G0_M_S2 * (scenario.sample_rate_hz / 2.0).sqrt(),
            sensor_rotation,
            sensor_gain,
            tach_offset_rad: plant.tach_phase_deg.to_radians(),
            stuck_value: [0.0; CHANNELS],
            stuck_latched: [false; CHANNELS],
            event_samples: {
                let mut e: Vec<u64> = scenario
                    .spring_changes
                    .iter()
                    .map(|c| c.at_s)
                    .chain(scenario.load_changes.iter().map(|l| l.at_s))
                    .map(|at| (at * scenario.sample_rate_hz - 1e-9).ceil().max(0.0) as u64)
                    .collect();
                e.sort_unstable();
                e
            },
            next_event: 0,
            speed_pieces,
            scenario: scenario.clone(),
        };
        sim.speed_rad_s = sim.speed_at(0.0);
        sim.update_system(0.0)?;
        Ok(sim)
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The true plant model (for tests that need its matrices).
    pub fn truth_model(&self) -> &ScreenModel {
        &self.truth_model
    }

    /// The true sensors, per support: measured = D · body-frame acceleration (gains times
    /// misalignment; for tests that check a commissioning).
    pub fn sensor_model(&self) -> [Matrix3<f64>; SUPPORTS] {
        std::array::from_fn(|s| {
            Matrix3::from_diagonal(&Vector3::new(
                self.sensor_gain[3 * s],
                self.sensor_gain[3 * s + 1],
                self.sensor_gain[3 * s + 2],
            )) * self.sensor_rotation[s]
        })
    }

    pub fn finished(&self) -> bool {
        self.sample >= self.total_samples
    }

    pub fn frames_emitted(&self) -> u64 {
        self.seq
    }

    pub fn total_frames(&self) -> u64 {
        self.total_samples.div_ceil(self.scenario.frame_len as u64)
    }

    /// Time of the next sample, s. A division, not a product with dt, so that scenario times
    /// land on exact samples (1/10240 is not exact in binary; 1228800/10240 is).
    pub fn time_s(&self) -> f64 {
        self.sample as f64 / self.scenario.sample_rate_hz
    }

    fn piece_at(&self, t: f64) -> Option<&SpeedPiece> {
        self.speed_pieces
            .iter()
            .find(|p| t < p.end_s)
            .or(self.speed_pieces.last())
    }

    fn speed_at(&self, t: f64) -> f64 {
        match self.piece_at(t) {
            Some(p) if p.end_s > p.start_s => {
                let x = ((t - p.start_s) / (p.end_s - p.start_s)).clamp(0.0, 1.0);
                p.from_rad_s + (p.to_rad_s - p.from_rad_s) * x
            }
            Some(p) => p.to_rad_s,
            None => 0.0,
        }
    }

    /// The operating phase at simulated time t.
    pub fn phase_at(&self, t: f64) -> PhaseKind {
        self.piece_at(t).map(|p| p.kind).unwrap_or(PhaseKind::Stopped)
    }

    fn scheduled_stiffness(&self, t: f64) -> [f64; SPRINGS] {
        std::array::from_fn(|j| self.springs[j].value(self.nominal_k[j], t))
    }

    fn scheduled_load(&self, t: f64) -> f64 {
        self.scenario
            .load_changes
            .iter()
            .filter(|l| l.at_s <= t)
            .map(|l| l.delta_kg)
            .sum()
    }

    /// Applies the stiffness and load scheduled for time t; refactors only if they changed.
    fn update_system(&mut self, t: f64) -> Result<(), NewmarkError> {
        let k = self.scheduled_stiffness(t);
        let load = self.scheduled_load(t);
        if k != self.stiffness || load != self.load_mass_kg || self.sample == 0 {
            let sys: System = springwatch_model::system_of(
                &self.truth_model,
                StiffnessModel::Consistent,
                &k,
                self.truth_model.mass_kg + load,
            );
            self.newmark.set_system(sys, &self.force_now)?;
            self.stiffness = k;
            self.load_mass_kg = load;
        }
        Ok(())
    }

    /// Simulates the next frame into `frame`. Returns the truth at its last sample, or None once
    /// the scenario is over (the frame is then left untouched). Allocation-free.
    ///
    /// Sample n is the plant at t = n·dt (n = 0: at rest, exciter at phase 0); the scenario's
    /// breaks and load steps take effect at the first sample at or after their `at_s`; ramps
    /// progress once per frame.
    pub fn fill_frame(&mut self, frame: &mut SensorFrame) -> Result<Option<TruthSnapshot>, NewmarkError> {
        if self.finished() {
            return Ok(None);
        }
        let n = (self.scenario.frame_len as u64).min(self.total_samples - self.sample) as usize;
        let t_frame = self.time_s();
        self.update_system(t_frame)?;
        frame.version = springwatch_wire::SENSOR_FRAME_VERSION;
        frame.frame_len = n as u32;
        frame.seq = self.seq;
        frame.first_sample_index = self.sample;
        frame.t0_s = t_frame;
        frame.sample_rate_hz = self.scenario.sample_rate_hz;
        frame.flags = frame_flags::SIMULATED;
        frame.channel_quality = [0; CHANNELS];
        let amb_f = self.scenario.ambient.force_rms_n;
        let amb_m = self.scenario.ambient.moment_rms_n_m;
        let two_pi = std::f64::consts::TAU;
        let mut truth = None;
        for i in 0..n {
            let t = self.time_s();
            let t_next = (self.sample + 1) as f64 / self.scenario.sample_rate_hz;
            let a = self.channel_map * self.newmark.acceleration();
            self.measure(a, t, &mut frame.accel_m_s2[i], &mut frame.channel_quality);
            frame.tach_angle_rad[i] = (self.phase_rad + self.tach_offset_rad).rem_euclid(two_pi);
            frame.tach_speed_rad_s[i] = self.speed_rad_s as f32;
            if i + 1 == n {
                truth = Some(self.snapshot(frame.seq, t));
            }
            // Advance to t + dt.
            while self.next_event < self.event_samples.len() && self.event_samples[self.next_event] <= self.sample + 1 {
                self.next_event += 1;
                self.update_system(t_next)?;
            }
            let w1 = self.speed_at(t_next);
            // Trapezoidal ∫Ω dt: exact for the linear run-up and coast-down ramps.
            self.phase_rad += 0.5 * (self.speed_rad_s + w1) * self.dt_s;
            if self.phase_rad > two_pi {
                self.phase_rad -= two_pi;
            }
            self.speed_rad_s = w1;
            let mut f = springwatch_model::exciter_force(&self.truth_model, w1, self.phase_rad);
            for o in &self.scenario.exciter_orders {
                let psi = o.order as f64 * self.phase_rad + o.phase_deg.to_radians();
                f += springwatch_model::exciter_force(&self.truth_model, w1, psi) * o.fraction;
            }
            if let Some(impacts) = &mut self.impacts {
                let deck_load_kg = impacts.nominal_deck_load_kg() + self.load_mass_kg;
                let mut hit = [0.0; DOF];
                impacts.add(deck_load_kg, &mut self.rng_impacts, &mut hit);
                for d in 0..DOF {
                    f[d] += hit[d];
                }
            }
            for d in 0..DOF {
                let rms = if d < 3 { amb_f } else { amb_m };
                if rms > 0.0 {
                    f[d] += rms * self.rng_ambient.sample::<f64, _>(StandardNormal);
                }
            }
            self.newmark.step(&f);
            self.force_now = f;
            self.sample += 1;
        }
        self.seq += 1;
        if self.finished() {
            frame.flags |= frame_flags::END_OF_STREAM;
        }
        Ok(truth)
    }

    fn snapshot(&self, seq: u64, t: f64) -> TruthSnapshot {
        let q = self.newmark.displacement();
        let v = self.newmark.velocity();
        let acc = self.newmark.acceleration();
        TruthSnapshot {
            seq,
            t_end_s: t,
            phase: self.phase_at(t),
            stiffness_n_per_m: self.stiffness,
            load_mass_kg: self.load_mass_kg,
            speed_rad_s: self.speed_rad_s,
            phase_rad: self.phase_rad,
            displacement: std::array::from_fn(|d| q[d]),
            velocity: std::array::from_fn(|d| v[d]),
            acceleration: std::array::from_fn(|d| acc[d]),
        }
    }

    /// What the twelve accelerometers report for true support accelerations `a` at time t.
    #[inline]
    fn measure(
        &mut self,
        a: SMatrix<f64, CHANNELS, 1>,
        t: f64,
        out: &mut [f32; CHANNELS],
        quality_flags: &mut [u32; CHANNELS],
    ) {
        for s in 0..SUPPORTS {
            let body = Vector3::new(a[3 * s], a[3 * s + 1], a[3 * s + 2]);
            let sensed = self.sensor_rotation[s] * body;
            for ax in 0..3 {
                let c = 3 * s + ax;
                let noise = if self.noise_rms_m_s2 > 0.0 {
                    self.noise_rms_m_s2 * self.rng_noise.sample::<f64, _>(StandardNormal)
                } else {
                    0.0
                };
                out[c] = (self.sensor_gain[c] * sensed[ax] + noise) as f32;
            }
        }
        for fault in &self.scenario.sensor_faults {
            let active = t >= fault.at_s && fault.duration_s.is_none_or(|d| t < fault.at_s + d);
            let c = fault.channel.index();
            if !active {
                if fault.kind == FaultKind::Stuck && t >= fault.at_s {
                    self.stuck_latched[c] = false;
                }
                continue;
            }
            match fault.kind {
                FaultKind::Gain => out[c] = (out[c] as f64 * fault.value) as f32,
                FaultKind::Bias => out[c] = (out[c] as f64 + fault.value) as f32,
                FaultKind::Stuck => {
                    if !self.stuck_latched[c] {
                        self.stuck_latched[c] = true;
                        self.stuck_value[c] = out[c];
                    }
                    out[c] = self.stuck_value[c];
                }
                FaultKind::Dropout => {
                    out[c] = f32::NAN;
                    quality_flags[c] |= quality::DROPOUT;
                }
            }
        }
    }
}
