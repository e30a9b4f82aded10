//! The fit's equations per regression sample: the kinematic residual (I − G·G⁺)·E·a (MODEL.md
//! "Sensor faults are not spring faults"), the dynamic residual M·q̈ + C·q̇ + K·q − F with
//! q = G⁺·E·a, its Jacobian in every parameter and the instruments (the same Jacobian evaluated
//! on the nominal model's response), and their sums over one pass through the samples.

use nalgebra::{Complex, Matrix6, SMatrix, Vector6};
use springwatch_model::{CHANNELS, DOF, SUPPORTS, ScreenModel};

use super::collect::{ORDER_LANES, Sample};
use super::parameters::ParameterIndex;
use crate::layout::ParamLayout;

pub(crate) type ChannelVector = SMatrix<f64, CHANNELS, 1>;
pub(crate) type ChannelMatrix = SMatrix<f64, CHANNELS, CHANNELS>;

/// Samples per batch for the residuals' correlation (batch means).
pub(crate) const BATCH: usize = 32;

/// The model at the current parameters.
pub(crate) struct State {
    pub e: ChannelMatrix,
    pub k: Matrix6<f64>,
    pub c: Matrix6<f64>,
    pub mv: Vector6<f64>,
    pub alpha: f64,
    pub kp: SMatrix<f64, DOF, CHANNELS>,
    pub cp: SMatrix<f64, DOF, CHANNELS>,
    pub mp: SMatrix<f64, DOF, CHANNELS>,
    pub force_sin: f64,
    pub force_cos: f64,
    /// The higher orders' factors (crate::commission::collect::HIGHER_ORDERS).
    pub orders: [f64; ORDER_LANES],
}

/// What the equations of every sample share: the screen, its groups and the channel geometry.
pub(crate) struct Equations<'a> {
    pub model: &'a ScreenModel,
    pub layout: &'a ParamLayout,
    /// Channel map G, its least-squares inverse G⁺, and the rigid-body residual projector
    /// Q = I − G·G⁺.
    pub g: SMatrix<f64, CHANNELS, DOF>,
    pub pinv: SMatrix<f64, DOF, CHANNELS>,
    pub q: ChannelMatrix,
    pub index: ParameterIndex,
}

/// One sample's equations, with the Jacobian and instrument rows written to the caller's buffers.
pub(crate) struct SampleEquations {
    /// The measured (uncorrected) accelerations.
    pub a: ChannelVector,
    /// The rigid-body (kinematic) residual Q·E·a.
    pub kinematic: ChannelVector,
    /// The dynamic residual M·q̈ + C·q̇ + K·q − F.
    pub dynamic: Vector6<f64>,
}

/// The accumulated normal equations of one pass, per dynamic row (weights applied after).
pub(crate) struct Pass {
    /// Per equation row: Σ z·Jᵀ (instruments against the Jacobian), Σ z·r, and (final pass
    /// only; empty otherwise) Σ z·zᵀ for the IV covariance.
    pub sum_zj: Vec<f64>,
    pub sum_zr: Vec<f64>,
    pub sum_zz: Vec<f64>,
    pub r2: [f64; DOF],
    /// Σ over batches of (Σ_batch r)², for the residuals' correlation.
    pub batch2: [f64; DOF],
    batch_sum: [f64; DOF],
    batch_len: usize,
    pub kin_batch2: f64,
    kin_batch_sum: [f64; CHANNELS],
    pub samples: usize,
    /// Σ over samples of the squared kinematic residual per channel.
    pub kin_r2: [f64; CHANNELS],
    pub s_aa: ChannelMatrix,
    /// Steady samples: the kinematic residual's harmonic (Σ r·e^{−iψ}), Σ r², and their count;
    /// what is left after the harmonic is the sensors' noise, whatever the calibration.
    pub harm: [Complex<f64>; CHANNELS],
    pub steady_r2: [f64; CHANNELS],
    pub steady_n: usize,
}

impl Pass {
    fn new(n_params: usize, with_zz: bool) -> Pass {
        Pass {
            sum_zj: vec![0.0; DOF * n_params * n_params],
            sum_zr: vec![0.0; DOF * n_params],
            sum_zz: if with_zz {
                vec![0.0; DOF * n_params * n_params]
            } else {
                Vec::new()
            },
            r2: [0.0; DOF],
            batch2: [0.0; DOF],
            batch_sum: [0.0; DOF],
            batch_len: 0,
            kin_batch2: 0.0,
            kin_batch_sum: [0.0; CHANNELS],
            samples: 0,
            kin_r2: [0.0; CHANNELS],
            s_aa: SMatrix::zeros(),
            harm: [Complex::new(0.0, 0.0); CHANNELS],
            steady_r2: [0.0; CHANNELS],
            steady_n: 0,
        }
    }

    fn add(&mut self, o: &Pass) {
        for (a, b) in self.sum_zj.iter_mut().zip(&o.sum_zj) {
            *a += b;
        }
        for (a, b) in self.sum_zz.iter_mut().zip(&o.sum_zz) {
            *a += b;
        }
        for (a, b) in self.sum_zr.iter_mut().zip(&o.sum_zr) {
            *a += b;
        }
        for r in 0..DOF {
            self.r2[r] += o.r2[r];
            self.batch2[r] += o.batch2[r];
        }
        for c in 0..CHANNELS {
            self.kin_r2[c] += o.kin_r2[c];
            self.harm[c] += o.harm[c];
            self.steady_r2[c] += o.steady_r2[c];
        }
        self.steady_n += o.steady_n;
        self.kin_batch2 += o.kin_batch2;
        self.samples += o.samples;
        self.s_aa += o.s_aa;
    }
}

impl Equations<'_> {
    pub fn new<'a>(model: &'a ScreenModel, layout: &'a ParamLayout) -> Equations<'a> {
        let g = model.channel_map();
        let gtg = g.transpose() * g;
        let pinv = gtg.try_inverse().unwrap_or_else(SMatrix::zeros) * g.transpose();
        let q = ChannelMatrix::identity() - g * pinv;
        Equations {
            model,
            layout,
            g,
            pinv,
            q,
            index: ParameterIndex::new(layout),
        }
    }

    pub fn state(&self, p: &nalgebra::DVector<f64>) -> State {
        let index = &self.index;
        let mut e = ChannelMatrix::zeros();
        for s in 0..SUPPORTS {
            for r in 0..3 {
                for c in 0..3 {
                    e[(3 * s + r, 3 * s + c)] = if r == c { 1.0 } else { 0.0 } + p[ParameterIndex::correction(s, r, c)];
                }
            }
        }
        let mut k = Matrix6::zeros();
        let mut cm = Matrix6::zeros();
        let beta0 = self.model.rayleigh_beta;
        for (gi, g) in self.layout.groups.iter().enumerate() {
            k.ger(g.nominal_n_per_m * p[index.stiffness(gi)], &g.line, &g.line, 1.0);
            cm.ger(g.nominal_n_per_m * beta0 * p[index.damping(gi)], &g.line, &g.line, 1.0);
        }
        let j0 = self.model.inertia_kg_m2;
        let m0 = self.model.mass_kg;
        let mv = Vector6::new(
            m0,
            m0,
            m0,
            j0[0] * p[index.inertia(0)],
            j0[1] * p[index.inertia(1)],
            j0[2] * p[index.inertia(2)],
        );
        let alpha = self.model.rayleigh_alpha * p[index.alpha()];
        let c_all = cm + Matrix6::from_diagonal(&(mv * alpha));
        let mdiag = Matrix6::from_diagonal(&mv);
        State {
            e,
            kp: k * self.pinv,
            cp: c_all * self.pinv,
            mp: mdiag * self.pinv,
            k,
            c: c_all,
            mv,
            alpha,
            force_sin: p[index.force_sin()],
            force_cos: p[index.force_cos()],
            orders: std::array::from_fn(|lane| p[index.order(lane)]),
        }
    }

    /// One sample's residuals; `jacobian[i]` and `instruments[i]` receive, per dynamic row, the
    /// derivative of the dynamic residual in parameter i and its instrument.
    pub fn sample(
        &self,
        state: &State,
        s: &Sample,
        jacobian: &mut [[f64; DOF]],
        instruments: &mut [[f64; DOF]],
    ) -> SampleEquations {
        let index = &self.index;
        let beta0 = self.model.rayleigh_beta;
        let alpha0 = self.model.rayleigh_alpha;
        let j0 = self.model.inertia_kg_m2;
        let fshape = self.model.force_shape;
        let a = ChannelVector::from_column_slice(&s.a);
        let v = ChannelVector::from_column_slice(&s.v);
        let d = ChannelVector::from_column_slice(&s.d);
        let ua = state.e * a;
        let kinematic = self.q * ua;
        let qa = self.pinv * ua;
        let qv = self.pinv * (state.e * v);
        let qd = self.pinv * (state.e * d);
        let orders: f64 = state.orders.iter().zip(&s.orders).map(|(p, f)| p * f).sum();
        let force = fshape * (state.force_sin * s.fs + state.force_cos * s.fc + orders);
        let dynamic = state.k * qd + state.c * qv + state.mv.component_mul(&qa) - force;
        // Simulated (instrument) channel signals: perfect sensors on the nominal model.
        let as_ = self.g * s.za;
        let vs = self.g * s.zv;
        let ds = self.g * s.zd;
        for sup in 0..SUPPORTS {
            for rr in 0..3 {
                let j = 3 * sup + rr;
                for cc in 0..3 {
                    let col = 3 * sup + cc;
                    let idx = ParameterIndex::correction(sup, rr, cc);
                    for row in 0..DOF {
                        jacobian[idx][row] =
                            state.kp[(row, j)] * d[col] + state.cp[(row, j)] * v[col] + state.mp[(row, j)] * a[col];
                        instruments[idx][row] =
                            state.kp[(row, j)] * ds[col] + state.cp[(row, j)] * vs[col] + state.mp[(row, j)] * as_[col];
                    }
                }
            }
        }
        for (gi, g) in self.layout.groups.iter().enumerate() {
            let (l, kn) = (g.line, g.nominal_n_per_m);
            let (ld, lv) = (l.dot(&qd), l.dot(&qv));
            let (zd, zv) = (l.dot(&s.zd), l.dot(&s.zv));
            for row in 0..DOF {
                jacobian[index.stiffness(gi)][row] = l[row] * kn * ld;
                instruments[index.stiffness(gi)][row] = l[row] * kn * zd;
                jacobian[index.damping(gi)][row] = l[row] * kn * beta0 * lv;
                instruments[index.damping(gi)][row] = l[row] * kn * beta0 * zv;
            }
        }
        for ax in 0..3 {
            let row = 3 + ax;
            let ci = index.inertia(ax);
            jacobian[ci] = [0.0; DOF];
            instruments[ci] = [0.0; DOF];
            jacobian[ci][row] = j0[ax] * (qa[row] + state.alpha * qv[row]);
            instruments[ci][row] = j0[ax] * (s.za[row] + state.alpha * s.zv[row]);
        }
        for row in 0..DOF {
            jacobian[index.alpha()][row] = alpha0 * state.mv[row] * qv[row];
            instruments[index.alpha()][row] = alpha0 * state.mv[row] * s.zv[row];
            jacobian[index.force_sin()][row] = -fshape[row] * s.fs;
            instruments[index.force_sin()][row] = -fshape[row] * s.fs;
            jacobian[index.force_cos()][row] = -fshape[row] * s.fc;
            instruments[index.force_cos()][row] = -fshape[row] * s.fc;
            for (lane, f) in s.orders.iter().enumerate() {
                jacobian[index.order(lane)][row] = -fshape[row] * f;
                instruments[index.order(lane)][row] = -fshape[row] * f;
            }
        }
        SampleEquations { a, kinematic, dynamic }
    }

    /// Accumulates one pass over `samples`.
    pub fn pass(&self, state: &State, samples: &[Sample], with_zz: bool) -> Pass {
        let n_params = self.index.count();
        let mut out = Pass::new(n_params, with_zz);
        let mut jr = vec![[0.0f64; DOF]; n_params];
        let mut zr = vec![[0.0f64; DOF]; n_params];
        for s in samples {
            let SampleEquations {
                a,
                kinematic: kin,
                dynamic: r,
            } = self.sample(state, s, &mut jr, &mut zr);
            out.s_aa += a * a.transpose();
            for c in 0..CHANNELS {
                out.kin_r2[c] += kin[c] * kin[c];
                out.kin_batch_sum[c] += kin[c];
            }
            if !s.transient {
                let rot = Complex::from_polar(1.0, -s.psi);
                for c in 0..CHANNELS {
                    out.harm[c] += rot * kin[c];
                    out.steady_r2[c] += kin[c] * kin[c];
                }
                out.steady_n += 1;
            }
            for row in 0..DOF {
                let base = row * n_params * n_params;
                let rr = r[row];
                out.r2[row] += rr * rr;
                out.batch_sum[row] += rr;
                for i in 0..n_params {
                    let zi = zr[i][row];
                    if zi == 0.0 {
                        continue;
                    }
                    out.sum_zr[row * n_params + i] += zi * rr;
                    let dst = &mut out.sum_zj[base + i * n_params..base + (i + 1) * n_params];
                    for (j, x) in dst.iter_mut().enumerate() {
                        *x += zi * jr[j][row];
                    }
                    if with_zz {
                        let dst = &mut out.sum_zz[base + i * n_params..base + (i + 1) * n_params];
                        for (j, x) in dst.iter_mut().enumerate() {
                            *x += zi * zr[j][row];
                        }
                    }
                }
            }
            out.samples += 1;
            out.batch_len += 1;
            if out.batch_len == BATCH {
                for row in 0..DOF {
                    out.batch2[row] += out.batch_sum[row] * out.batch_sum[row];
                    out.batch_sum[row] = 0.0;
                }
                out.kin_batch2 += out.kin_batch_sum.iter().map(|x| x * x).sum::<f64>();
                out.kin_batch_sum = [0.0; CHANNELS];
                out.batch_len = 0;
            }
        }
        out
    }

    /// Both cores: two halves of the samples in parallel.
    pub fn pass_parallel(&self, state: &State, samples: &[Sample], with_zz: bool) -> Pass {
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, 4);
        let chunk = samples.len().div_ceil(threads).max(1);
        let parts: Vec<Pass> = std::thread::scope(|sc| {
            let handles: Vec<_> = samples
                .chunks(chunk)
                .map(|ch| sc.spawn(move || self.pass(state, ch, with_zz)))
                .collect();
            handles.into_iter().filter_map(|h| h.join().ok()).collect()
        });
        let mut total = Pass::new(self.index.count(), with_zz);
        for p in &parts {
            total.add(p);
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::DVector;
    use springwatch_model::ScreenParams;

    use super::*;

    /// The analytic Jacobian of the dynamic residual matches finite differences.
    #[test]
    fn dynamic_jacobian_matches_finite_differences() {
        let screen = ScreenParams::slk3661w();
        let model = ScreenModel::new(&screen);
        let layout = ParamLayout::new(&model);
        let equations = Equations::new(&model, &layout);
        let index = equations.index;
        let n_params = index.count();
        let mut p = DVector::from_fn(n_params, |i, _| 0.01 * ((i * 7919 % 13) as f64 - 6.0) / 6.0);
        for gi in 0..index.groups {
            p[index.stiffness(gi)] += 1.0;
            p[index.damping(gi)] += 1.0;
        }
        for a in 0..3 {
            p[index.inertia(a)] += 1.0;
        }
        p[index.alpha()] += 1.0;
        p[index.force_sin()] += 1.0;
        let s = Sample {
            a: std::array::from_fn(|c| 3.0 + (c as f64 * 1.3).sin()),
            v: std::array::from_fn(|c| 0.05 * (c as f64 * 0.7).cos()),
            d: std::array::from_fn(|c| 0.001 * (c as f64 * 0.3).sin()),
            fs: 1.2e6,
            fc: -0.4e6,
            orders: [2.0e4, -1.0e4, 0.5e4, 0.3e4],
            zd: Vector6::repeat(0.001),
            zv: Vector6::repeat(0.01),
            za: Vector6::repeat(1.0),
            transient: false,
            psi: 0.3,
        };
        // The residual written out independently of `Equations::sample`.
        let resid = |p: &DVector<f64>| -> Vector6<f64> {
            let state = equations.state(p);
            let a = ChannelVector::from_column_slice(&s.a);
            let v = ChannelVector::from_column_slice(&s.v);
            let d = ChannelVector::from_column_slice(&s.d);
            let qa = equations.pinv * (state.e * a);
            let qv = equations.pinv * (state.e * v);
            let qd = equations.pinv * (state.e * d);
            state.k * qd + state.c * qv + state.mv.component_mul(&qa)
                - model.force_shape
                    * (state.force_sin * s.fs
                        + state.force_cos * s.fc
                        + state.orders.iter().zip(&s.orders).map(|(p, f)| p * f).sum::<f64>())
        };
        let mut jacobian = vec![[0.0f64; DOF]; n_params];
        let mut instruments = vec![[0.0f64; DOF]; n_params];
        let eq = equations.sample(&equations.state(&p), &s, &mut jacobian, &mut instruments);
        assert_eq!(eq.dynamic, resid(&p));
        for i in 0..n_params {
            let h = 1e-6;
            let mut pp = p.clone();
            pp[i] += h;
            let mut pm = p.clone();
            pm[i] -= h;
            let fd = (resid(&pp) - resid(&pm)) / (2.0 * h);
            for row in 0..DOF {
                let j_an = jacobian[i][row];
                let tol = 1e-5 * (fd[row].abs() + j_an.abs()) + 1e-3;
                assert!(
                    (j_an - fd[row]).abs() <= tol,
                    "param {i} row {row}: analytic {j_an} vs fd {}",
                    fd[row]
                );
            }
        }
    }
}
