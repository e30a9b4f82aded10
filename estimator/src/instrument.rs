//! Instruments for the IV fit: the response of the model with the current estimate to the
//! known exciter force (estimator/README.md "Why instrumental variables").
//!
//! The measured response also carries the unknown ambient forcing and sensor noise, which sit in
//! the regressors and in the equation error alike; plain least squares would be biased by them.
//! The model's own response to the exciter alone is free of both, yet tracks the measured
//! response closely: correlating the equation with it removes the bias. It is simulated at the
//! regression rate, driven by the same filtered force (Λ commutes with the linear model).

use nalgebra::Vector6;
use springwatch_model::{Newmark, NewmarkError, SPRINGS, ScreenModel, StiffnessModel, system_of};

use crate::layout::{PMAX, ParamLayout};

#[derive(Debug, Clone)]
pub struct InstrumentModel {
    model: ScreenModel,
    newmark: Newmark,
    dt_s: f64,
    force_now: Vector6<f64>,
}

impl InstrumentModel {
    pub fn new(model: &ScreenModel, dt_s: f64) -> Result<InstrumentModel, NewmarkError> {
        let sys = system_of(
            model,
            StiffnessModel::Consistent,
            &model.nominal_stiffness_n_per_m,
            model.mass_kg,
        );
        Ok(InstrumentModel {
            model: model.clone(),
            newmark: Newmark::new(sys, dt_s, &Vector6::zeros())?,
            dt_s,
            force_now: Vector6::zeros(),
        })
    }

    /// Uses the parameters θ (relative to nominal) from now on; the state stays continuous.
    pub fn set_parameters(&mut self, layout: &ParamLayout, theta: &[f64; PMAX]) -> Result<(), NewmarkError> {
        // Keep the instrument model physical whatever the estimate does.
        let mut th = *theta;
        for t in th.iter_mut().take(layout.n) {
            *t = t.clamp(0.2, 2.0);
        }
        let k: [f64; SPRINGS] = layout.spring_stiffness(&th, &self.model.nominal_stiffness_n_per_m);
        let mass = self.model.mass_kg * th[layout.mass_index];
        let sys = system_of(&self.model, StiffnessModel::Consistent, &k, mass);
        self.newmark.set_system(sys, &self.force_now)
    }

    /// Back to rest (after a stream gap the filtered force restarts from zero too).
    pub fn reset(&mut self) -> Result<(), NewmarkError> {
        let sys = *self.newmark.system();
        self.newmark = Newmark::new(sys, self.dt_s, &Vector6::zeros())?;
        self.force_now = Vector6::zeros();
        Ok(())
    }

    /// Advances one regression sample under the filtered force `force`; returns the model's
    /// filtered displacement, velocity and acceleration.
    #[inline]
    pub fn step(&mut self, force: &Vector6<f64>) -> (Vector6<f64>, Vector6<f64>, Vector6<f64>) {
        self.newmark.step(force);
        self.force_now = *force;
        (
            *self.newmark.displacement(),
            *self.newmark.velocity(),
            *self.newmark.acceleration(),
        )
    }
}
