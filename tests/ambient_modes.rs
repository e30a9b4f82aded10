//! What the ambient response holds (issue 15, items 1 and 2): the paper's screen at light
//! damping, driven by material impacts and a real drive's exciter orders. After tach-synchronous
//! order removal (`estimator::orders`) the exciter lines are gone into the floor around them,
//! and the suspension modes stand above the sensor noise; covariance-driven SSI on 100 s of the
//! residual finds all six (`estimator::modal`).

mod common;

use springwatch_estimator::modal::{ModalPole, SsiSettings, fdd_peaks, ssi_cov};
use springwatch_estimator::orders::OrderRemover;
use springwatch_model::{CHANNELS, ChannelId, ScreenParams, suspension_modes};
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;

/// Welch PSD at one frequency (Hann-windowed segments of `seg` samples, averaged), one-sided,
/// units²/Hz; a Goertzel recursion per segment.
fn psd_at(x: &[f64], fs: f64, seg: usize, f_hz: f64) -> f64 {
    let w: Vec<f64> = (0..seg)
        .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / seg as f64).cos())
        .collect();
    let norm: f64 = w.iter().map(|v| v * v).sum::<f64>() * fs;
    let coeff = 2.0 * (std::f64::consts::TAU * f_hz / fs).cos();
    let mut total = 0.0;
    let mut count = 0;
    for chunk in x.chunks_exact(seg).step_by(1) {
        let (mut s1, mut s2) = (0.0, 0.0);
        for (v, wi) in chunk.iter().zip(&w) {
            let s0 = v * wi + coeff * s1 - s2;
            (s2, s1) = (s1, s0);
        }
        total += s1 * s1 + s2 * s2 - coeff * s1 * s2;
        count += 1;
    }
    2.0 * total / count as f64 / norm
}

/// Each mode's pole: the nearest one within 3 % not taken by a mode matched before (greedy,
/// closest pairs first); `None` where a mode has none. Poles left over are spurious.
fn match_poles(modes: &[springwatch_model::Mode], poles: &[ModalPole]) -> Vec<Option<ModalPole>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (m, mode) in modes.iter().enumerate() {
        for (p, q) in poles.iter().enumerate() {
            let rel = (q.freq_hz / mode.freq_hz - 1.0).abs();
            if rel < 0.03 {
                pairs.push((rel, m, p));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![None; modes.len()];
    let mut taken = vec![false; poles.len()];
    for (_, m, p) in pairs {
        if out[m].is_none() && !taken[p] {
            out[m] = Some(poles[p]);
            taken[p] = true;
        }
    }
    out
}

fn db(ratio: f64) -> f64 {
    10.0 * ratio.log10()
}

#[test]
fn without_the_orders_the_ambient_response_shows_the_suspension_modes() {
    let scenario = Scenario::load(&common::config("scenarios/light-ambient.toml")).expect("scenario");
    let screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let fs = scenario.sample_rate_hz;
    let mut remover = OrderRemover::new(3, 0.2, fs);
    // The steady part after the run-up, the canceller's settling and the filters' transients.
    let keep_from_s = 28.0;
    let (mut raw, mut residual): (Vec<Vec<f64>>, Vec<Vec<f64>>) =
        (vec![Vec::new(); CHANNELS], vec![Vec::new(); CHANNELS]);
    let mut frame = SensorFrame::boxed_zeroed();
    while sim.fill_frame(&mut frame).expect("step").is_some() {
        for i in 0..frame.len() {
            let mut a: [f64; CHANNELS] = frame.accel_m_s2[i].map(f64::from);
            let before = a;
            remover.remove(frame.tach_angle_rad[i], &mut a);
            if frame.t0_s + i as f64 / fs >= keep_from_s {
                for ch in 0..CHANNELS {
                    raw[ch].push(before[ch]);
                    residual[ch].push(a[ch]);
                }
            }
        }
    }
    let seg = (8.0 * fs) as usize; // 0.125 Hz resolution
    let noise_psd = (scenario.noise_density_g_per_sqrt_hz * 9.80665).powi(2);
    let f0 = screen.exciter.speed_rad_s / std::f64::consts::TAU;

    // Order lines: raw, residual, and the residual's floor 0.5–1.5 Hz either side.
    println!("| order | Hz | raw line over floor, dB | residual line over floor, dB |");
    for k in 1..=3 {
        let f = k as f64 * f0;
        let ch = ChannelId::all().position(|c| c.to_string() == "1y").expect("1y");
        let floor: f64 = [-1.5, -1.0, -0.5, 0.5, 1.0, 1.5]
            .iter()
            .map(|d| psd_at(&residual[ch], fs, seg, f + d))
            .sum::<f64>()
            / 6.0;
        let (line_raw, line_res) = (psd_at(&raw[ch], fs, seg, f), psd_at(&residual[ch], fs, seg, f));
        println!(
            "| {k}× | {f:.2} | {:.1} | {:.1} |",
            db(line_raw / floor),
            db(line_res / floor)
        );
        assert!(db(line_raw / floor) > 40.0, "order {k} is a line in the raw signal");
        assert!(
            db(line_res / floor) < 6.0,
            "order {k} left in the residual: {:.1} dB",
            db(line_res / floor)
        );
    }

    // The modes of the plant as simulated (its damping factor), each at its best channel.
    let truth = sim.truth_model();
    let modes = suspension_modes(truth, truth.mass_kg, &truth.nominal_stiffness_n_per_m);
    println!("| mode | Hz | ζ | best channel | peak over sensor noise, dB |");
    let mut over = Vec::new();
    for (m, mode) in modes.iter().enumerate() {
        let (best, peak) = (0..CHANNELS)
            .map(|ch| (ch, psd_at(&residual[ch], fs, seg, mode.freq_hz)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .expect("channels");
        let above = db(peak / noise_psd);
        println!(
            "| {} | {:.2} | {:.3} | {} | {above:.1} |",
            m + 1,
            mode.freq_hz,
            mode.damping_ratio,
            ChannelId::all().nth(best).map(|c| c.to_string()).unwrap_or_default()
        );
        over.push(above);
    }
    assert!(
        over.iter().cloned().fold(f64::NEG_INFINITY, f64::max) > 20.0,
        "{over:?}"
    );
    assert!(
        over.iter().all(|&d| d > 6.0),
        "every mode stands above the noise: {over:?}"
    );

    // SSI-cov on the residual, block-averaged to 20 Hz.
    let factor = (fs / 20.0).round() as usize;
    let n = residual[0].len() / factor;
    let decimated: Vec<[f64; CHANNELS]> = (0..n)
        .map(|k| {
            std::array::from_fn(|ch| residual[ch][k * factor..(k + 1) * factor].iter().sum::<f64>() / factor as f64)
        })
        .collect();
    let dt = factor as f64 / fs;
    let found = ssi_cov(&decimated, dt, &SsiSettings::default());
    println!("| mode | truth Hz | SSI Hz | truth ζ | SSI ζ |");
    for (m, mode) in modes.iter().enumerate() {
        let nearest = found.iter().min_by(|a, b| {
            (a.freq_hz - mode.freq_hz)
                .abs()
                .total_cmp(&(b.freq_hz - mode.freq_hz).abs())
        });
        match nearest {
            Some(q) => println!(
                "| {} | {:.4} | {:.4} | {:.4} | {:.4} |",
                m + 1,
                mode.freq_hz,
                q.freq_hz,
                mode.damping_ratio,
                q.damping_ratio
            ),
            None => println!(
                "| {} | {:.4} | – | {:.4} | – |",
                m + 1,
                mode.freq_hz,
                mode.damping_ratio
            ),
        }
    }
    println!("SSI found {} stable poles: {found:?}", found.len());
    // The comparison: FDD on the same data (20 s segments, 0.01 Hz grid).
    let fdd = fdd_peaks(&decimated, dt, 400, (0.5, 6.0), 0.01);
    println!("FDD found {}: {fdd:?}", fdd.len());
    for (m, mode) in modes.iter().enumerate() {
        if let Some(q) = fdd.iter().min_by(|a, b| {
            (a.freq_hz - mode.freq_hz)
                .abs()
                .total_cmp(&(b.freq_hz - mode.freq_hz).abs())
        }) {
            println!(
                "FDD | {} | {:.4} | {:.4} | {:.4} | {:.4} |",
                m + 1,
                mode.freq_hz,
                q.freq_hz,
                mode.damping_ratio,
                q.damping_ratio
            );
        }
    }
    // 100 s of data: Au's floor for the bounce mode is √(ζ / (2π N_c)) ≈ 0.3 % (N_c ≈ 240
    // cycles); each of the six within 1.5 %, damping within a factor of 2, one pole per mode.
    let matched = match_poles(&modes, &found);
    for (mode, q) in modes.iter().zip(&matched) {
        let q = q.unwrap_or_else(|| panic!("no pole for {mode:?} in {found:?}"));
        assert!((q.freq_hz / mode.freq_hz - 1.0).abs() < 0.015, "{mode:?} vs {q:?}");
        assert!(
            (0.5..2.0).contains(&(q.damping_ratio / mode.damping_ratio)),
            "{mode:?} vs {q:?}"
        );
    }
}

/// The light-ambient plant for `seed`: its modes, and 100 s of the order-free residual
/// block-averaged to 20 Hz, Δt.
fn residual_window(seed: u64) -> (Vec<springwatch_model::Mode>, Vec<[f64; CHANNELS]>, f64) {
    let mut scenario = Scenario::load(&common::config("scenarios/light-ambient.toml")).expect("scenario");
    scenario.seed = seed;
    let screen = ScreenParams::load(&common::config("slk3661w-light.toml")).expect("screen");
    let mut sim = PlantSim::new(&screen, &scenario).expect("sim");
    let fs = scenario.sample_rate_hz;
    let factor = (fs / 20.0).round() as usize;
    let mut remover = OrderRemover::new(3, 0.2, fs);
    let (mut block, mut filled) = ([0.0; CHANNELS], 0usize);
    let mut out = Vec::new();
    let mut frame = SensorFrame::boxed_zeroed();
    while sim.fill_frame(&mut frame).expect("step").is_some() {
        for i in 0..frame.len() {
            let mut a: [f64; CHANNELS] = frame.accel_m_s2[i].map(f64::from);
            remover.remove(frame.tach_angle_rad[i], &mut a);
            if frame.t0_s + i as f64 / fs < 28.0 {
                continue;
            }
            for (b, v) in block.iter_mut().zip(&a) {
                *b += v / factor as f64;
            }
            filled += 1;
            if filled == factor {
                out.push(block);
                (block, filled) = ([0.0; CHANNELS], 0);
            }
        }
    }
    let truth = sim.truth_model();
    let modes = suspension_modes(truth, truth.mass_kg, &truth.nominal_stiffness_n_per_m).to_vec();
    (modes, out, factor as f64 / fs)
}

/// Over several seeds, the scatter of SSI's frequencies against Au's floor for the window,
/// √(ζ / (2π f T)) (MODEL.md; a bound no method beats): each mode's rms relative error is
/// printed with its ratio to the floor, and must stay within 3× of it.
/// `SPRINGWATCH_MODAL_SEEDS=N` for more (default 12, README's figure).
#[test]
fn ssi_frequency_scatter_stays_near_aus_floor() {
    let seeds: u64 = std::env::var("SPRINGWATCH_MODAL_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(12);
    let mut sq = [0.0f64; 6];
    let mut floor = [0.0f64; 6];
    let (mut missing, mut spurious, mut hits) = (0usize, 0usize, [0u64; 6]);
    for seed in 0..seeds {
        let (modes, y, dt) = residual_window(1000 + seed);
        let window_s = y.len() as f64 * dt;
        let found = ssi_cov(&y, dt, &SsiSettings::default());
        let matched = match_poles(&modes, &found);
        spurious += found.len() - matched.iter().flatten().count();
        for (m, (mode, q)) in modes.iter().zip(&matched).enumerate() {
            floor[m] = (mode.damping_ratio / (std::f64::consts::TAU * mode.freq_hz * window_s)).sqrt();
            match q {
                Some(q) => {
                    sq[m] += (q.freq_hz / mode.freq_hz - 1.0).powi(2);
                    hits[m] += 1;
                }
                None => missing += 1,
            }
        }
    }
    println!("| mode | found in | rms error % | Au floor % | ratio |");
    for m in 0..6 {
        let rms = (sq[m] / hits[m].max(1) as f64).sqrt();
        println!(
            "| {} | {}/{seeds} | {:.3} | {:.3} | {:.2} |",
            m + 1,
            hits[m],
            100.0 * rms,
            100.0 * floor[m],
            rms / floor[m]
        );
        assert!(
            rms < 3.0 * floor[m],
            "mode {}: {rms} against a floor of {}",
            m + 1,
            floor[m]
        );
    }
    println!(
        "missed {missing} of {} mode-windows; {spurious} spurious poles",
        6 * seeds
    );
    assert!(
        missing as u64 * 10 <= 6 * seeds,
        "{missing} of {} mode-windows missed",
        6 * seeds
    );
}
