//! Release-mode harness: the estimator core's cost per 256-sample frame (HdrHistogram) and its
//! real-time factor, on frames simulated beforehand (the simulation is not timed).
//!
//! `cargo bench --bench estimator_core [-- --seconds N] [--json FILE] [--no-modal] [--pause-us N [--spin-pause]] [--evict-kib N]`
//!
//! `--pause-us` sleeps that long before each frame (at real time the estimator waits 25 ms for
//! the next); `--evict-kib` reads that much other memory before each frame (what a neighbour
//! does to the caches meanwhile). Both are outside the timed step: they show what the step
//! costs when it runs cold (docs/latency.md "Processing at real time").
//!
//! Also timed: the commissioned core's calibration drift (estimator::drift) at a publication,
//! with and without working D out again for a new load, and the tracker's estimate with its
//! steady data weighed by their bias (commissioned) and unweighed (each detector test, one per
//! frame at most, solves one such estimate).

use std::time::Instant;

use hdrhistogram::Histogram;
use springwatch_estimator::{EstimatorConfig, EstimatorCore};
use springwatch_model::ScreenParams;
use springwatch_producer::{PlantSim, Scenario};
use springwatch_wire::SensorFrame;
use springwatch_wire::estimate::StiffnessEstimate;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let seconds: f64 = arg("--seconds").map(|s| s.parse()).transpose()?.unwrap_or(300.0);
    let screen = ScreenParams::slk3661w();
    // A run-up, steady operation with a break, so that change detection and publishing are in
    // the measured path too.
    let scenario = Scenario::from_toml_str(
        &format!(
            "seed = 3\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {}\n\
             [[spring_change]]\nspring = \"k1y\"\nat_s = {}\nfactor = 0.85\n",
            seconds - 8.0,
            seconds / 2.0
        ),
        "bench scenario",
    )?;
    let mut sim = PlantSim::new(&screen, &scenario)?;
    // `--no-modal`: without the modal tracker, for its share of the cost.
    let mut cfg = EstimatorConfig::default();
    cfg.modal.enabled = !args.iter().any(|a| a == "--no-modal");
    let mut core = EstimatorCore::new(&screen, cfg)?;
    let mut frame = SensorFrame::boxed_zeroed();
    let mut out = StiffnessEstimate::zeroed();
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut busy_ns: u128 = 0;
    let mut frames = 0u64;
    let mut published = 0u64;
    let warmup_frames = 400;
    let pause = arg("--pause-us")
        .map(|s| s.parse::<u64>())
        .transpose()?
        .map(std::time::Duration::from_micros);
    // `--spin-pause`: wait the pause spinning, awake, instead of sleeping.
    let spin_pause = args.iter().any(|a| a == "--spin-pause");
    let evict_kib: usize = arg("--evict-kib").map(|s| s.parse()).transpose()?.unwrap_or(0);
    let mut other_memory = vec![1u64; evict_kib * 128];
    while sim.fill_frame(&mut frame)?.is_some() {
        if let Some(p) = pause {
            if spin_pause {
                let until = Instant::now() + p;
                while Instant::now() < until {
                    std::hint::spin_loop();
                }
            } else {
                std::thread::sleep(p);
            }
        }
        if evict_kib > 0 {
            // Written, so that the lines are owned elsewhere, as a neighbour's would be.
            for (i, x) in other_memory.iter_mut().enumerate().step_by(8) {
                *x = x.wrapping_add(i as u64);
            }
            std::hint::black_box(&other_memory);
        }
        let t = Instant::now();
        let p = core.step(&frame, &mut out);
        let ns = t.elapsed().as_nanos();
        frames += 1;
        published += p as u64;
        if frames > warmup_frames {
            busy_ns += ns;
            hist.record(ns as u64)?;
        }
    }
    let measured_frames = frames.saturating_sub(warmup_frames);
    let data_s = measured_frames as f64 * scenario.frame_len as f64 / scenario.sample_rate_hz;
    let rtf = data_s / (busy_ns as f64 * 1e-9);
    println!(
        "estimator core, {} frames of {} samples at {} Hz ({data_s:.1} s of data), {published} estimates published",
        measured_frames, scenario.frame_len, scenario.sample_rate_hz
    );
    println!(
        "per frame: p50 {:.1} µs  p90 {:.1} µs  p99 {:.1} µs  p99.9 {:.1} µs  max {:.1} µs",
        hist.value_at_quantile(0.5) as f64 / 1e3,
        hist.value_at_quantile(0.9) as f64 / 1e3,
        hist.value_at_quantile(0.99) as f64 / 1e3,
        hist.value_at_quantile(0.999) as f64 / 1e3,
        hist.max() as f64 / 1e3
    );
    println!("real-time factor: {rtf:.0}× (target ≥ 500×; p99 target ≤ 50 µs)");
    // The modal tracker's SSI runs on its own thread beside the core: its time counts in the
    // total, not in the per-frame figures.
    let (worker_ns, windows) = core.modal_worker();
    let total_rtf = data_s / ((busy_ns as f64 + worker_ns as f64) * 1e-9);
    println!(
        "modal tracker: {windows} windows, {:.1} ms of worker time per window; core + worker {total_rtf:.0}× real time",
        worker_ns as f64 / windows.max(1) as f64 / 1e6
    );
    let (restate_ns, follow_ns) = drift_cost(&screen)?;
    println!(
        "calibration drift per publication (commissioned): {:.1} µs at a new load, {:.1} µs at the same load",
        restate_ns / 1e3,
        follow_ns / 1e3
    );
    let (weighed_ns, unweighed_ns) = weighing_cost(core_n(&screen));
    let (weighed_max_ns, unweighed_max_ns) = weighing_cost(springwatch_estimator::layout::PMAX);
    println!(
        "tracker estimate: {:.1} µs with steady data weighed by their bias (commissioned), {:.1} µs unweighed ({} parameters); at the most parameters ({}): {:.1} and {:.1} µs",
        weighed_ns / 1e3,
        unweighed_ns / 1e3,
        core_n(&screen),
        springwatch_estimator::layout::PMAX,
        weighed_max_ns / 1e3,
        unweighed_max_ns / 1e3
    );
    if let Some(path) = arg("--json") {
        let j = serde_json::json!({
            "frames": measured_frames,
            "data_s": data_s,
            "real_time_factor": rtf,
            "p50_ns": hist.value_at_quantile(0.5),
            "p90_ns": hist.value_at_quantile(0.9),
            "p99_ns": hist.value_at_quantile(0.99),
            "p999_ns": hist.value_at_quantile(0.999),
            "max_ns": hist.max(),
            "modal_windows": windows,
            "modal_worker_ns": worker_ns,
            "total_real_time_factor": total_rtf,
            "drift_restate_ns": restate_ns,
            "drift_follow_ns": follow_ns,
            "tracker_weighed_ns": weighed_ns,
            "tracker_unweighed_ns": unweighed_ns,
            "tracker_weighed_max_params_ns": weighed_max_ns,
            "tracker_unweighed_max_params_ns": unweighed_max_ns,
        });
        std::fs::write(path, serde_json::to_string_pretty(&j)?)?;
    }
    Ok(())
}

/// Mean time of `CalibrationDrift::update`, ns: with the load moved each time (D worked out
/// again), and at the same load (T and the covariance only).
fn drift_cost(screen: &ScreenParams) -> anyhow::Result<(f64, f64)> {
    use springwatch_estimator::drift::{CalibrationDrift, TERMS};
    use springwatch_estimator::layout::ParamLayout;
    use springwatch_estimator::linalg::{Mat, Vecp};
    let model = springwatch_model::ScreenModel::new(screen);
    let layout = ParamLayout::new(&model);
    let sigma = [1e-3; TERMS];
    let mut theta = Vecp::zeros();
    for i in 0..layout.n {
        theta[i] = 1.0;
    }
    let mut drift = CalibrationDrift::new(&model, &layout, sigma, &theta)
        .ok_or_else(|| anyhow::anyhow!("no steady response at rated speed"))?;
    let gain = Mat::identity();
    let rounds = 2000;
    let t = Instant::now();
    for r in 0..rounds {
        theta[layout.mass_index] = 1.0 + 0.01 * (r % 2) as f64 + 0.005;
        std::hint::black_box(drift.update(&model, &layout, &theta, (&gain, &gain)));
    }
    let restate = t.elapsed().as_nanos() as f64 / rounds as f64;
    let t = Instant::now();
    for _ in 0..rounds {
        std::hint::black_box(drift.update(&model, &layout, &theta, (&gain, &gain)));
    }
    let follow = t.elapsed().as_nanos() as f64 / rounds as f64;
    Ok((restate, follow))
}

fn core_n(screen: &ScreenParams) -> usize {
    springwatch_estimator::layout::ParamLayout::new(&springwatch_model::ScreenModel::new(screen)).n
}

/// Mean time of `Tracker::posterior` on a segment of steady blocks, ns: with a bias covariance
/// S set (`Tracker::set_steady_systematic`) and with none.
fn weighing_cost(n: usize) -> (f64, f64) {
    use springwatch_estimator::linalg::Mat;
    use springwatch_estimator::tracker::{BlockStats, Tracker};
    let time = |s: Mat| {
        let mut tr = Tracker::new(n, 0.5, 2, 3600, 1e-7);
        tr.set_steady_systematic(s);
        for k in 0..40 {
            let mut b = BlockStats::empty(k as f64 * 0.5);
            b.t1_s = b.t0_s + 0.5;
            b.valid = true;
            b.steady = true;
            for i in 0..n {
                for j in 0..n {
                    // Diagonally dominant, with coupling and a little asymmetry, as IV's A is.
                    let x = 1e3 / (1.0 + (i as f64 - j as f64).abs()) + if i > j { 10.0 } else { 0.0 };
                    b.a[(i, j)] = if i == j { 1e4 } else { x };
                    b.m[(i, j)] = if i == j {
                        1e4
                    } else {
                        1e3 / (1.0 + (i as f64 - j as f64).abs())
                    };
                }
                b.c[i] = 1e4;
            }
            tr.push_block(b);
            while tr.work().is_some() {}
        }
        let rounds = 20_000;
        let t = Instant::now();
        for _ in 0..rounds {
            std::hint::black_box(tr.posterior());
        }
        t.elapsed().as_nanos() as f64 / rounds as f64
    };
    let mut s = Mat::zeros();
    for i in 0..n {
        for j in 0..n {
            s[(i, j)] = 1e-6 * if i == j { 2.0 } else { 0.5 };
        }
    }
    (time(s), time(Mat::zeros()))
}
