//! The model against MODEL.md: matrix entries, reference figures, Newmark properties.

use nalgebra::{Matrix6, Vector6};
use springwatch_model::paper::{PAPER_FAILED_K1Y_N_PER_M, amplitude_change_signs, paper_failure_types, render_signs};
use springwatch_model::{
    HarmonicFit, Newmark, OperatingPoint, ScreenModel, ScreenParams, SpringId, StiffnessModel, System, exciter_force,
    steady_state, system_of,
};

fn paper() -> (ScreenParams, ScreenModel) {
    let p = ScreenParams::slk3661w();
    let m = ScreenModel::new(&p);
    (p, m)
}

fn k1y() -> SpringId {
    "k1y".parse().expect("name")
}

/// K's entries written out by hand from MODEL.md's u_x = x + φ·pz, u_y = y + θ·px − γ·pz,
/// u_z = z − φ·px for p1 = (−s1, 0, c1), p2 = (s2, 0, c2), p3 = (−s3, 0, −c3), p4 = (s4, 0, −c4).
fn k_by_hand(s: [f64; 4], c: [f64; 4], kx: [f64; 4], ky: [f64; 4], kz: [f64; 4]) -> Matrix6<f64> {
    let px = [-s[0], s[1], -s[2], s[3]];
    let pz = [c[0], c[1], -c[2], -c[3]];
    let sum = |f: &dyn Fn(usize) -> f64| (0..4).map(f).sum::<f64>();
    let mut k = Matrix6::zeros();
    k[(0, 0)] = sum(&|i| kx[i]);
    k[(0, 4)] = sum(&|i| kx[i] * pz[i]);
    k[(1, 1)] = sum(&|i| ky[i]);
    k[(1, 3)] = sum(&|i| -ky[i] * pz[i]);
    k[(1, 5)] = sum(&|i| ky[i] * px[i]);
    k[(2, 2)] = sum(&|i| kz[i]);
    k[(2, 4)] = sum(&|i| -kz[i] * px[i]);
    k[(3, 3)] = sum(&|i| ky[i] * pz[i] * pz[i]);
    k[(3, 5)] = sum(&|i| -ky[i] * pz[i] * px[i]);
    k[(4, 4)] = sum(&|i| kx[i] * pz[i] * pz[i] + kz[i] * px[i] * px[i]);
    k[(5, 5)] = sum(&|i| ky[i] * px[i] * px[i]);
    for r in 0..6 {
        for col in 0..r {
            k[(r, col)] = k[(col, r)];
        }
    }
    k
}

#[test]
fn stiffness_matrix_is_symmetric_psd_and_matches_the_hand_derived_entries() {
    let (p, m) = paper();
    // Unequal stiffnesses so that no symmetry hides a sign error.
    let mut k = p.stiffness_n_per_m();
    for (j, kj) in k.iter_mut().enumerate() {
        *kj *= 1.0 + 0.037 * j as f64;
    }
    let km = m.stiffness_matrix(&k);
    let per = |axis: usize| -> [f64; 4] { std::array::from_fn(|i| k[3 * i + axis]) };
    let expected = k_by_hand([2.4; 4], [1.8; 4], per(0), per(1), per(2));
    assert!((km - expected).abs().max() < 1e-6 * km.abs().max(), "{km}\n{expected}");
    assert_eq!(km, km.transpose());
    let eig = km.symmetric_eigenvalues();
    assert!(eig.iter().all(|&e| e >= -1e-9 * km.abs().max()), "eigenvalues {eig}");
}

#[test]
fn paper_variant_is_eq21_as_printed_and_asymmetric() {
    let (p, m) = paper();
    let k = p.stiffness_n_per_m();
    let printed = m.stiffness_matrix_of(StiffnessModel::PaperEq21Printed, &k);
    let consistent = m.stiffness_matrix(&k);
    let (ky1, ky2, ky3, ky4) = (k[1], k[4], k[7], k[10]);
    let (s, c) = (2.4, 1.8);
    // The three misprints, as printed.
    assert!((printed[(1, 1)] - (ky1 + ky2 + ky3 - ky4)).abs() < 1e-6);
    assert!((printed[(1, 3)] - (c * ky1 + c * ky2 - c * ky3 + c * ky4)).abs() < 1e-6);
    assert!((printed[(1, 5)] - (s * ky1 - s * ky2 + s * ky3 + s * ky4)).abs() < 1e-6);
    // The transposed entries are right (up to the paper's rotation sign convention).
    assert!((printed[(3, 1)] + consistent[(3, 1)]).abs() < 1e-6);
    assert!((printed[(5, 1)] + consistent[(5, 1)]).abs() < 1e-6);
    assert!(printed != printed.transpose());
}

fn close_rel(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want.abs()
}

#[test]
fn reference_figures_within_a_tenth_of_a_percent() {
    let (_, m) = paper();
    let healthy = steady_state(&m, &OperatingPoint::rated(&m))
        .expect("solve")
        .dof_amplitudes();
    assert!(close_rel(healthy[0], 7.844e-3, 1e-3), "x {}", healthy[0]);
    assert!(close_rel(healthy[1], 7.960e-3, 1e-3), "y {}", healthy[1]);
    assert!(close_rel(healthy[5], 9.35e-4, 1e-3), "θ {}", healthy[5]);
    for i in [2, 3, 4] {
        assert!(healthy[i] < 1e-15, "dof {i} = {}", healthy[i]);
    }
    let mut op = OperatingPoint::rated(&m);
    op.stiffness_n_per_m[k1y().index()] = PAPER_FAILED_K1Y_N_PER_M;
    let failed = steady_state(&m, &op).expect("solve").dof_amplitudes();
    assert!(close_rel(failed[1], 7.943e-3, 1e-3), "y {}", failed[1]);
    assert!(close_rel(failed[3], 3.68e-5, 1e-3), "γ {}", failed[3]);
    assert!(close_rel(failed[5], 9.17e-4, 1e-3), "θ {}", failed[5]);
    assert!(failed[2] < 1e-15 && failed[4] < 1e-15);

    // Healthy support amplitudes at βz = 89°.
    let p89 = ScreenParams::slk3661w().with_direction_deg([45.0, 45.0, 89.0]);
    let m89 = ScreenModel::new(&p89);
    let s = steady_state(&m89, &OperatingPoint::rated(&m89))
        .expect("solve")
        .support_amplitudes(&m89);
    let want = [
        [7.888, 10.203, 0.252],
        [7.888, 5.718, 0.135],
        [7.800, 10.203, 0.252],
        [7.800, 5.718, 0.135],
    ];
    for i in 0..4 {
        for a in 0..3 {
            // Three printed digits: 0.1 % or half a unit of the last digit.
            let w = want[i][a] * 1e-3;
            assert!(
                (s[i][a] - w).abs() <= (1e-3 * w).max(0.6e-6),
                "support {} axis {a}: {} vs {w}",
                i + 1,
                s[i][a]
            );
        }
    }
}

#[test]
fn paper_variant_gives_the_papers_own_figures() {
    let (_, m) = paper();
    let mut op = OperatingPoint::rated(&m);
    op.stiffness_model = StiffnessModel::PaperEq21Printed;
    let healthy = steady_state(&m, &op).expect("solve").dof_amplitudes();
    assert!(close_rel(healthy[1], 7.840e-3, 1e-3), "y {}", healthy[1]);
    op.stiffness_n_per_m[k1y().index()] = PAPER_FAILED_K1Y_N_PER_M;
    let failed = steady_state(&m, &op).expect("solve").dof_amplitudes();
    // MODEL.md prints 1.99e-5: half a unit of its last digit.
    assert!((failed[3] - 1.99e-5).abs() <= 0.005e-5, "γ {}", failed[3]);
}

#[test]
fn sign_table_matches_model_md() {
    let p89 = ScreenParams::slk3661w().with_direction_deg([45.0, 45.0, 89.0]);
    let want = [
        "0000 ---+ 0000",
        "0000 ~-+- 0000",
        "0000 ~-~~ 0000",
        "0000 -~-~ 0000",
        "0000 ~-~~ 0000",
        "0000 ~-~- 0000",
    ];
    for (f, w) in paper_failure_types().iter().zip(want) {
        let signs = amplitude_change_signs(&p89, &f.springs, &Default::default()).expect("solve");
        assert_eq!(render_signs(&signs), w, "{}", f.name);
    }
}

fn undamped(m: &ScreenModel) -> System {
    let s = system_of(m, StiffnessModel::Consistent, &m.nominal_stiffness_n_per_m, m.mass_kg);
    System {
        damping: Matrix6::zeros(),
        ..s
    }
}

#[test]
fn undamped_free_newmark_conserves_energy() {
    let (_, m) = paper();
    let zero = Vector6::zeros();
    let mut n = Newmark::new(undamped(&m), 1.0 / 10240.0, &zero).expect("newmark");
    n.set_state(
        Vector6::new(0.01, -0.02, 0.005, 1e-3, -2e-3, 3e-3),
        Vector6::new(0.1, 0.0, -0.05, 0.0, 0.01, 0.0),
        &zero,
    );
    let e0 = n.energy_j();
    let mut worst: f64 = 0.0;
    for _ in 0..100_000 {
        n.step(&zero);
        worst = worst.max((n.energy_j() - e0).abs() / e0);
    }
    assert!(worst < 1e-9, "relative energy drift {worst:e}");
}

#[test]
fn newmark_requires_a_positive_time_step() {
    let (_, m) = paper();
    let s = undamped(&m);
    for dt in [0.0, -1e-4, f64::NAN, f64::INFINITY] {
        assert!(Newmark::new(s, dt, &Vector6::zeros()).is_err(), "dt = {dt}");
    }
}

#[test]
fn damped_newmark_from_rest_settles_to_the_steady_state() {
    let (_, m) = paper();
    let dt = 1.0 / 10240.0;
    let w = m.rated_speed_rad_s;
    let sys = system_of(&m, StiffnessModel::Consistent, &m.nominal_stiffness_n_per_m, m.mass_kg);
    let mut n = Newmark::new(sys, dt, &Vector6::zeros()).expect("newmark");
    let steps = (20.0 / dt) as usize;
    let mut fits = [HarmonicFit::new(); 6];
    let mut peak: f64 = 0.0;
    for i in 1..=steps {
        let phase = w * i as f64 * dt;
        n.step(&exciter_force(&m, w, phase));
        peak = peak.max(n.displacement()[1].abs());
        if i > steps - 10240 {
            for (d, f) in fits.iter_mut().enumerate() {
                f.add(phase, n.displacement()[d]);
            }
        }
    }
    let want = steady_state(&m, &OperatingPoint::rated(&m))
        .expect("solve")
        .dof_amplitudes();
    for d in 0..6 {
        let got = fits[d].amplitude().expect("fit");
        // Metres and radians alike.
        assert!((got - want[d]).abs() < 1e-6, "dof {d}: {got} vs {}", want[d]);
    }
    // The start-up transient is about 8 cm (MODEL.md "Reference figures").
    assert!(peak > 0.02, "start-up transient peak {peak}");
}

#[test]
fn stiffness_change_refactors_and_keeps_the_state_continuous() {
    let (p, m) = paper();
    let dt = 1.0 / 10240.0;
    let w = m.rated_speed_rad_s;
    let sys = system_of(&m, StiffnessModel::Consistent, &m.nominal_stiffness_n_per_m, m.mass_kg);
    let mut n = Newmark::new(sys, dt, &Vector6::zeros()).expect("newmark");
    let mut k = p.stiffness_n_per_m();
    k[k1y().index()] = PAPER_FAILED_K1Y_N_PER_M;
    let failed = system_of(&m, StiffnessModel::Consistent, &k, m.mass_kg);
    let steps = (30.0 / dt) as usize;
    let mut fit = HarmonicFit::new();
    let mut f_now = Vector6::zeros();
    for i in 1..=steps {
        let phase = w * i as f64 * dt;
        if i == steps / 3 {
            let before = *n.displacement();
            n.set_system(failed, &f_now).expect("refactor");
            assert_eq!(*n.displacement(), before);
        }
        let f = exciter_force(&m, w, phase);
        n.step(&f);
        f_now = f;
        if i > steps - 10240 {
            fit.add(phase, n.displacement()[3]);
        }
    }
    let mut op = OperatingPoint::rated(&m);
    op.stiffness_n_per_m = k;
    let want = steady_state(&m, &op).expect("solve").dof_amplitudes()[3];
    let got = fit.amplitude().expect("fit");
    assert!((got - want).abs() < 1e-8, "γ after failure {got} vs {want}");
}

#[test]
fn every_published_figure_that_cannot_match_has_a_note() {
    use springwatch_model::paper::{PAPER_HEALTHY, PAPER_K1Y_FAILED, mismatch_note};
    let (_, m) = paper();
    for (failed, published) in [(false, PAPER_HEALTHY), (true, PAPER_K1Y_FAILED)] {
        let mut op = OperatingPoint::rated(&m);
        if failed {
            op.stiffness_n_per_m[k1y().index()] = PAPER_FAILED_K1Y_N_PER_M;
        }
        let got = steady_state(&m, &op).expect("solve").dof_amplitudes();
        for (d, want) in published.as_si().iter().enumerate() {
            // Three printed significant digits: a match is within half a unit of the last.
            let tol = if *want == 0.0 {
                1e-12
            } else {
                0.5 * 10f64.powf(want.abs().log10().floor() - 2.0)
            };
            let matches = (got[d] - want).abs() <= tol;
            assert_eq!(
                mismatch_note(failed, d).is_some(),
                !matches,
                "failed={failed} dof {d}: model {} paper {want}",
                got[d]
            );
        }
    }
}
