//! The suspension modes tracked online (issue 15 items 3 and 6): the estimator core on the
//! light-damping screen driven by material impacts, every published mode scored against the
//! simulated plant's own modes (`truth`, only here).

mod common;

use springwatch_estimator::{EstimatorConfig, EstimatorCore};
use springwatch_model::{DOF, ScreenModel, ScreenParams, matching_modes, suspension_modes};
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::{ModeEstimate, StiffnessEstimate};

/// Per published window and mode: (estimate, truth).
struct Scored {
    mode: usize,
    freq_hz: f64,
    sigma_hz: f64,
    damping: f64,
    sigma_damping: f64,
    truth_hz: f64,
    truth_damping: f64,
    window_s: f64,
    window_end_s: f64,
}

/// A break of one spring in steady operation: (spring, at stream time s, factor).
type Break = Option<(&'static str, f64, f64)>;

/// The light-ambient plant for `seed` with `steady_s` of steady operation (and a break): every
/// distinct window's identified modes scored against the plant's (window-mean stiffness and
/// load), the number of windows, and every published mode (for the determinism check).
fn run(seed: u64, steady_s: f64, brk: Break) -> (Vec<Scored>, usize, Vec<[ModeEstimate; DOF]>) {
    let mut scenario = Scenario::load(&common::config("scenarios/light-ambient.toml")).expect("scenario");
    scenario.seed = seed;
    scenario.phases[1].duration_s = steady_s;
    if let Some((spring, at_s, factor)) = brk {
        let text = format!(
            "seed = 1\n[[phase]]\nkind = \"steady\"\nduration_s = 1.0\n[[spring_change]]\nspring = \"{spring}\"\nat_s = {at_s}\nfactor = {factor}\n"
        );
        let with = Scenario::from_toml_str(&text, "break").expect("break");
        scenario.spring_changes = with.spring_changes;
    }
    let screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let mut core = EstimatorCore::new(&screen, EstimatorConfig::default()).expect("core");
    let nominal_model = ScreenModel::new(&screen);
    let nominal = suspension_modes(
        &nominal_model,
        nominal_model.mass_kg,
        &nominal_model.nominal_stiffness_n_per_m,
    );
    let mut frame = SensorFrame::boxed_zeroed();
    let mut est = StiffnessEstimate::zeroed();
    let mut out = Vec::new();
    let mut all = Vec::new();
    let mut history: Vec<([f64; 12], f64, f64)> = Vec::new();
    let mut last_window = f64::NEG_INFINITY;
    let mut windows = 0;
    while let Some(t) = sim.fill_frame(&mut frame).expect("step") {
        history.push((t.stiffness_n_per_m, t.load_mass_kg, t.t_end_s));
        if !core.step(&frame, &mut est) {
            continue;
        }
        all.push(est.modes);
        let w = est.modes[0].window_end_s;
        if w <= last_window || est.modes.iter().all(|m| m.window_s == 0.0) {
            continue;
        }
        last_window = w;
        windows += 1;
        // The plant over the window: its mean stiffness and load.
        let from = w - est.modes[0].window_s;
        let inside: Vec<_> = history.iter().filter(|h| h.2 > from && h.2 <= w).collect();
        let n = inside.len().max(1) as f64;
        let k: [f64; 12] = std::array::from_fn(|j| inside.iter().map(|h| h.0[j]).sum::<f64>() / n);
        let load = inside.iter().map(|h| h.1).sum::<f64>() / n;
        let truth_model = sim.truth_model();
        let mass = truth_model.mass_kg + load;
        let truth = suspension_modes(truth_model, mass, &k);
        let slots = matching_modes(&nominal, &truth, &truth_model.mass_matrix(mass));
        for (i, m) in est.modes.iter().enumerate() {
            if m.identified() {
                out.push(Scored {
                    mode: i,
                    freq_hz: m.freq_hz,
                    sigma_hz: m.sigma_freq_hz,
                    damping: m.damping_ratio,
                    sigma_damping: m.sigma_damping,
                    truth_hz: slots[i].freq_hz,
                    truth_damping: slots[i].damping_ratio,
                    window_s: m.window_s,
                    window_end_s: w,
                });
            }
        }
    }
    (out, windows, all)
}

/// Per mode: windows found, mean and rms z, 3σ coverage of frequency and damping, and the rms
/// error in units of Au's floor at the plant's own frequency and damping. Printed as README's
/// table; returns (found fraction, frequency coverage) per mode.
fn table(all: &[Scored], windows: usize) -> Vec<(f64, f64)> {
    println!("{windows} windows, {} published mode values", all.len());
    println!(
        "| mode | found in | mean z | rms z | 3σ coverage, frequency | 3σ coverage, damping | rms error / Au's floor |"
    );
    println!("|---|---|---|---|---|---|---|");
    (0..DOF)
        .map(|m| {
            let v: Vec<&Scored> = all.iter().filter(|s| s.mode == m).collect();
            let n = v.len().max(1) as f64;
            let z: Vec<f64> = v.iter().map(|s| (s.freq_hz - s.truth_hz) / s.sigma_hz).collect();
            let mean = z.iter().sum::<f64>() / n;
            let rms = (z.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
            let cov = z.iter().filter(|x| x.abs() <= 3.0).count() as f64 / n;
            let au = (v
                .iter()
                .map(|s| {
                    let floor =
                        s.truth_hz * (s.truth_damping / (std::f64::consts::TAU * s.truth_hz * s.window_s)).sqrt();
                    ((s.freq_hz - s.truth_hz) / floor).powi(2)
                })
                .sum::<f64>()
                / n)
                .sqrt();
            let zd = v
                .iter()
                .filter(|s| ((s.damping - s.truth_damping) / s.sigma_damping).abs() <= 3.0)
                .count() as f64
                / n;
            println!(
                "| {} | {}/{windows} | {mean:.2} | {rms:.2} | {cov:.3} | {zd:.3} | {au:.2} |",
                m + 1,
                v.len()
            );
            (v.len() as f64 / windows.max(1) as f64, cov)
        })
        .collect()
}

/// Healthy steady operation: every mode is found in most windows, and its σ covers the truth.
/// `SPRINGWATCH_MODAL_SEEDS=N` for README's figure (default 4 seeds of 600 s).
#[test]
fn tracked_modes_are_within_their_sigma_of_the_plants_modes() {
    let seeds: u64 = std::env::var("SPRINGWATCH_MODAL_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    let mut all = Vec::new();
    let mut windows = 0;
    for seed in 0..seeds {
        let (s, w, _) = run(2000 + seed, 600.0, None);
        all.extend(s);
        windows += w;
    }
    for (m, (found, cov)) in table(&all, windows).into_iter().enumerate() {
        assert!(found >= 0.7, "mode {} found in only {found:.2} of the windows", m + 1);
        assert!(cov >= 0.95, "mode {}: 3σ coverage {cov:.3}", m + 1);
    }
}

/// A 10 % break of k1y in steady operation: the windows after it follow the plant's new modes,
/// and the bounce-and-pitch modes visibly move.
#[test]
fn the_tracked_modes_follow_a_break() {
    let (scored, windows, _) = run(3001, 500.0, Some(("k1y", 250.0, 0.9)));
    // The mode the break moves most: its estimates move with it (means before and after).
    let mean = |m: usize, after: bool, f: &dyn Fn(&Scored) -> f64| {
        let v: Vec<f64> = scored
            .iter()
            .filter(|s| {
                s.mode == m
                    && (if after {
                        s.window_end_s - s.window_s >= 250.0
                    } else {
                        s.window_end_s <= 250.0
                    })
            })
            .map(f)
            .collect();
        // No value: NaN, so that the mode is left out below.
        v.iter().sum::<f64>() / v.len() as f64
    };
    let shift = |m: usize, f: &dyn Fn(&Scored) -> f64| mean(m, true, f) / mean(m, false, f) - 1.0;
    let moved = (0..DOF)
        .filter(|&m| shift(m, &|s| s.freq_hz).is_finite())
        .max_by(|&a, &b| {
            shift(a, &|s| s.truth_hz)
                .abs()
                .total_cmp(&shift(b, &|s| s.truth_hz).abs())
        })
        .expect("modes");
    let (truth_shift, est_shift) = (shift(moved, &|s| s.truth_hz), shift(moved, &|s| s.freq_hz));
    println!(
        "mode {}: the plant's frequency moved {:.2} %, the tracked one {:.2} %",
        moved + 1,
        100.0 * truth_shift,
        100.0 * est_shift
    );
    assert!(
        truth_shift < -0.01 && (est_shift / truth_shift - 1.0).abs() < 0.3,
        "{truth_shift} vs {est_shift}"
    );
    let after: Vec<Scored> = scored
        .into_iter()
        .filter(|s| s.window_end_s - s.window_s >= 250.0)
        .collect();
    let covered = after
        .iter()
        .filter(|s| ((s.freq_hz - s.truth_hz) / s.sigma_hz).abs() <= 3.0)
        .count();
    println!(
        "{windows} windows; after the break {covered} of {} mode values within 3σ",
        after.len()
    );
    assert!(after.len() >= 20, "{} mode values after the break", after.len());
    assert!(
        covered as f64 >= 0.95 * after.len() as f64,
        "{covered} of {}",
        after.len()
    );
}

/// The worker thread does not make the result depend on timing: the same frames give the same
/// published modes, bit for bit.
#[test]
fn the_published_modes_do_not_depend_on_the_worker_threads_timing() {
    let (_, w1, a) = run(4001, 200.0, None);
    let (_, w2, b) = run(4001, 200.0, None);
    assert!(w1 >= 3 && w1 == w2, "{w1} and {w2} windows");
    assert!(a == b, "published modes differ between two runs of the same frames");
}

/// The paper's screen at its heavy damping (b = 0.02): the modes damped beyond
/// `modal.max_damping` are published as not tracked and are never identified.
#[test]
fn heavily_damped_modes_are_published_as_not_tracked() {
    let mut scenario = Scenario::load(&common::config("scenarios/healthy.toml")).expect("scenario");
    scenario.phases.truncate(2);
    let screen = ScreenParams::slk3661w();
    let model = ScreenModel::new(&screen);
    let nominal = suspension_modes(&model, model.mass_kg, &model.nominal_stiffness_n_per_m);
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let mut core = EstimatorCore::new(&screen, EstimatorConfig::default()).expect("core");
    let mut frame = SensorFrame::boxed_zeroed();
    let mut est = StiffnessEstimate::zeroed();
    let mut published = 0;
    while sim.fill_frame(&mut frame).expect("step").is_some() {
        if core.step(&frame, &mut est) {
            published += 1;
            for (mode, m) in nominal.iter().zip(&est.modes) {
                let heavy = mode.damping_ratio > EstimatorConfig::default().modal.max_damping;
                assert_eq!(!m.tracked(), heavy, "{mode:?}: {m:?}");
                assert!(!(heavy && m.identified()), "{mode:?}: {m:?}");
            }
        }
    }
    assert!(published > 100);
    assert!(
        nominal.iter().any(|m| m.damping_ratio > 0.1),
        "the paper's screen has heavy modes"
    );
}

/// What the six frequencies alone know about the springs (issue 15 item 4, the comparison it
/// asks before combining): the Fisher information of one 120 s window, at the published σ (2×
/// Au's floor), in the directions (all four k_iy together; the two contrasts 1+2 against 3+4 and
/// 1+3 against 2+4; the twist 1−2−3+4) and the mass, each alone with everything else known (an
/// optimistic bound). On the paper's screen, symmetric in z, the z contrast and the twist move
/// no frequency to first order: frequencies alone cannot size a single k_iy, the mode shapes
/// must (MODEL.md, K = MΦΛΦᵀM). (All four k_iy and the mass scale the frequencies together:
/// jointly only their ratio is seen, unless the mass comes from the harmonic fit.)
#[test]
fn what_one_window_of_modal_frequencies_knows_about_the_springs() {
    let screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    let model = ScreenModel::new(&screen);
    let k0 = model.nominal_stiffness_n_per_m;
    let m0 = model.mass_kg;
    let base = suspension_modes(&model, m0, &k0);
    let window_s = 120.0;
    let sigma: Vec<f64> = base
        .iter()
        .map(|m| 2.0 * m.freq_hz * (m.damping_ratio / (std::f64::consts::TAU * m.freq_hz * window_s)).sqrt())
        .collect();
    let vertical = [1usize, 4, 7, 10];
    let directions: [(&str, [f64; 5]); 5] = [
        ("all four k_iy", [1.0, 1.0, 1.0, 1.0, 0.0]),
        ("k1y+k2y − k3y−k4y", [1.0, 1.0, -1.0, -1.0, 0.0]),
        ("k1y+k3y − k2y−k4y", [1.0, -1.0, 1.0, -1.0, 0.0]),
        ("twist k1y−k2y−k3y+k4y", [1.0, -1.0, -1.0, 1.0, 0.0]),
        ("mass", [0.0, 0.0, 0.0, 0.0, 1.0]),
    ];
    // ∂f_i/∂(direction) by central differences of the relative parameters.
    let h = 1e-4;
    let freqs = |dir: &[f64; 5], step: f64| {
        let mut k = k0;
        for (j, &s) in vertical.iter().enumerate() {
            k[s] = k0[s] * (1.0 + step * dir[j]);
        }
        let mass = m0 * (1.0 + step * dir[4]);
        let modes = suspension_modes(&model, mass, &k);
        matching_modes(&base, &modes, &model.mass_matrix(mass)).map(|m| m.freq_hz)
    };
    for (name, dir) in &directions {
        let (up, down) = (freqs(dir, h), freqs(dir, -h));
        // Information about the step size along this direction alone (the others known).
        let info: f64 = (0..DOF)
            .map(|i| ((up[i] - down[i]) / (2.0 * h) / sigma[i]).powi(2))
            .sum();
        let s = 1.0 / info.sqrt();
        if s < 1.0 {
            println!(
                "one 120 s window of modal frequencies: σ({name}) = {:.2} % per spring",
                100.0 * s
            );
        } else {
            println!("one 120 s window of modal frequencies: {name} not determined (no first-order information)");
        }
        // Supports 1, 3 at −x and 2, 4 at +x; 1, 2 at +z and 3, 4 at −z, with k1y = k3y and
        // k2y = k4y: the screen is symmetric in z, so the z contrast (which couples bounce and
        // roll, K_yγ) and the twist move the frequencies only to second order.
        let invisible = name.starts_with("twist") || name.starts_with("k1y+k2y");
        if invisible {
            assert!(s > 0.05, "{name} seen in the frequencies: σ {s}");
        } else {
            assert!(s.is_finite() && s < 0.05, "{name}: σ {s}");
        }
    }
}
