//! One Newmark step plus the twelve support accelerations: the producer's per-sample cost.
//! README reports it as a multiple of real time at 10 240 Hz.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector6;
use springwatch_model::{Newmark, ScreenModel, ScreenParams, StiffnessModel, exciter_force, system_of};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let m = ScreenModel::new(&ScreenParams::slk3661w());
    let dt = 1.0 / 10240.0;
    let sys = system_of(&m, StiffnessModel::Consistent, &m.nominal_stiffness_n_per_m, m.mass_kg);
    let mut n = Newmark::new(sys, dt, &Vector6::zeros()).expect("newmark");
    let g = m.channel_map();
    let w = m.rated_speed_rad_s;
    let mut phase = 0.0f64;
    c.bench_function("newmark_step_plus_12_support_accelerations", |b| {
        b.iter(|| {
            phase += w * dt;
            let f = exciter_force(&m, w, phase);
            n.step(black_box(&f));
            black_box(g * n.acceleration())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
