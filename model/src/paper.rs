//! The paper's published figures and its diagnosis rules, recomputed from the model
//! (MODEL.md "Reference figures", "Where the paper is wrong", "Amplitude-change signs").

use crate::matrices::{ScreenModel, StiffnessModel};
use crate::params::ScreenParams;
use crate::springs::{SUPPORTS, SpringId};
use crate::steady::{OperatingPoint, SingularAtSpeed, steady_state};

/// k1y in the paper's failure case, N/m (−30 % of 931 800).
pub const PAPER_FAILED_K1Y_N_PER_M: f64 = 652_260.0;

/// A figure the paper prints, DOF order x, y, z (mm) and γ, φ, θ (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PublishedAmplitudes {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub gamma_rad: f64,
    pub phi_rad: f64,
    pub theta_rad: f64,
}

impl PublishedAmplitudes {
    /// In SI (m, rad), `q` order.
    pub fn as_si(&self) -> [f64; 6] {
        [
            self.x_mm * 1e-3,
            self.y_mm * 1e-3,
            self.z_mm * 1e-3,
            self.gamma_rad,
            self.phi_rad,
            self.theta_rad,
        ]
    }
}

/// The paper's healthy steady amplitudes (its "peak to peak", in fact single amplitudes).
pub const PAPER_HEALTHY: PublishedAmplitudes = PublishedAmplitudes {
    x_mm: 7.82,
    y_mm: 7.80,
    z_mm: 0.0,
    gamma_rad: 0.0,
    phi_rad: 0.0,
    theta_rad: 4.79e-4,
};

/// The paper's amplitudes with k1y reduced to 652 260 N/m.
pub const PAPER_K1Y_FAILED: PublishedAmplitudes = PublishedAmplitudes {
    x_mm: 7.82,
    y_mm: 7.79,
    z_mm: 0.96,
    gamma_rad: 0.2e-4,
    phi_rad: 0.75e-4,
    theta_rad: 9.40e-4,
};

/// Why a published figure cannot be matched by the consistent model (one line, citing MODEL.md),
/// by DOF index; None where the consistent model agrees with the paper to its printed digits.
pub fn mismatch_note(failed: bool, dof: usize) -> Option<&'static str> {
    match (failed, dof) {
        (_, 0) => Some(
            "x: the paper prints 7.82 where every linear reading, eq 21 as printed included, gives 7.844 (MODEL.md \"Where the paper is wrong\")",
        ),
        (true, 5) => Some(
            "θ: 9.40e-4 lies between the consistent 9.17e-4 and the printed-eq-21 10.4e-4; no linear reading gives it (MODEL.md \"Where the paper is wrong\")",
        ),
        (_, 1) => Some(
            "y: the paper's value matches eq 21 as printed (K22 −k4y misprint), not the symmetric K (MODEL.md \"Where the paper is wrong\")",
        ),
        (false, 5) => Some(
            "θ: 4.79e-4 is not reproducible by any linear reading; all give 9.3–10.2e-4 (MODEL.md \"Where the paper is wrong\")",
        ),
        (true, 2) | (true, 4) => Some(
            "z, φ: exactly zero at βz = 90° because (x, z, φ) and (y, γ, θ) decouple with every support at y' = 0 (MODEL.md \"Where the paper is wrong\")",
        ),
        (true, 3) => Some(
            "γ: the paper's 0.2e-4 matches eq 21 as printed (1.99e-5); the consistent model gives 3.68e-5 (MODEL.md \"Where the paper is wrong\")",
        ),
        _ => None,
    }
}

/// A y-spring failure type of the paper's Table 2.
#[derive(Debug, Clone, PartialEq)]
pub struct FailureType {
    /// "k1y", "k1y & k2y", …
    pub name: String,
    pub springs: Vec<SpringId>,
    /// The paper's Table 3 reading, x of supports 1–4 | y | z (MODEL.md's right column).
    pub paper_reading: &'static str,
}

/// The six failure types of the paper's Table 2.
pub fn paper_failure_types() -> Vec<FailureType> {
    let y = |i: usize| SpringId::new(i, crate::springs::Axis::Y);
    let table: [(&[usize], &str); 6] = [
        (&[1], "---- -+-+ ++++"),
        (&[2], "++++ +-+- ++++"),
        (&[1, 2], "~~~~ ~~~~ ++++"),
        (&[1, 3], "---- ~~++ ~~~~"),
        (&[1, 4], "~~~~ ~~~~ ~~~~"),
        (&[2, 4], "++++ +-+- ~~~~"),
    ];
    table
        .iter()
        .map(|(supports, reading)| {
            let springs: Vec<SpringId> = supports.iter().filter_map(|&i| y(i)).collect();
            FailureType {
                name: springs.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(" & "),
                springs,
                paper_reading: reading,
            }
        })
        .collect()
}

/// Sign of one support amplitude's change A − A0 over a set of failures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChangeSign {
    /// Exactly zero everywhere (decoupled).
    Zero,
    Increase,
    Decrease,
    /// Changes sign over the range, or stays near zero.
    Mixed,
}

impl ChangeSign {
    pub fn symbol(self) -> char {
        match self {
            ChangeSign::Zero => '0',
            ChangeSign::Increase => '+',
            ChangeSign::Decrease => '-',
            ChangeSign::Mixed => '~',
        }
    }
}

/// The twelve support amplitudes in the sign table's order: x of supports 1–4, y of 1–4,
/// z of 1–4 (m).
pub fn support_amplitudes_xyz(model: &ScreenModel, op: &OperatingPoint) -> Result<[f64; 12], SingularAtSpeed> {
    let amps = steady_state(model, op)?.support_amplitudes(model);
    Ok(std::array::from_fn(|j| amps[j % SUPPORTS][j / SUPPORTS]))
}

/// How the amplitude-change table is computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignTableGrid {
    /// Largest stiffness reduction, relative (0.3 = 30 %).
    pub max_reduction: f64,
    /// Grid points per failed spring, including 0 (the origin of a double grid is left out).
    pub points: usize,
    /// |ΔA|/A0 below this everywhere counts as exactly zero.
    pub zero_rel: f64,
    /// |ΔA|/A0 below this at some point makes the sign "~" (stays near zero).
    pub near_zero_rel: f64,
}

impl Default for SignTableGrid {
    fn default() -> Self {
        SignTableGrid {
            max_reduction: 0.3,
            points: 31,
            zero_rel: 1e-12,
            near_zero_rel: 1e-9,
        }
    }
}

/// Signs of A − A0 of the twelve support amplitudes when `springs` lose 0..max_reduction each
/// (every combination on the grid but all-zero), at the screen's rated point (MODEL.md
/// "Amplitude-change signs"; the paper used βz = 89°: pass a screen with that direction).
pub fn amplitude_change_signs(
    screen: &ScreenParams,
    springs: &[SpringId],
    grid: &SignTableGrid,
) -> Result<[ChangeSign; 12], SingularAtSpeed> {
    let model = ScreenModel::new(screen);
    let base = OperatingPoint::rated(&model);
    let a0 = support_amplitudes_xyz(&model, &base)?;
    let n = grid.points.max(2);
    let step = grid.max_reduction / (n - 1) as f64;
    let combos = n.pow(springs.len() as u32);
    let mut all_zero = [true; 12];
    let mut any_pos = [false; 12];
    let mut any_neg = [false; 12];
    let mut any_near = [false; 12];
    for combo in 1..combos {
        let mut op = base;
        let mut c = combo;
        for s in springs {
            let r = (c % n) as f64 * step;
            c /= n;
            op.stiffness_n_per_m[s.index()] *= 1.0 - r;
        }
        let a = support_amplitudes_xyz(&model, &op)?;
        for j in 0..12 {
            let d = (a[j] - a0[j]) / a0[j].max(f64::MIN_POSITIVE);
            if d.abs() >= grid.zero_rel {
                all_zero[j] = false;
            }
            if d.abs() < grid.near_zero_rel {
                any_near[j] = true;
            } else if d > 0.0 {
                any_pos[j] = true;
            } else {
                any_neg[j] = true;
            }
        }
    }
    Ok(std::array::from_fn(|j| {
        if all_zero[j] {
            ChangeSign::Zero
        } else if any_near[j] || (any_pos[j] && any_neg[j]) {
            ChangeSign::Mixed
        } else if any_pos[j] {
            ChangeSign::Increase
        } else {
            ChangeSign::Decrease
        }
    }))
}

/// "0000 ---+ 0000" style rendering, groups of four (x | y | z).
pub fn render_signs(signs: &[ChangeSign; 12]) -> String {
    signs
        .chunks(4)
        .map(|c| c.iter().map(|s| s.symbol()).collect::<String>())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The variant the paper's figures come from, for side-by-side reproduction.
pub const PAPER_VARIANT: StiffnessModel = StiffnessModel::PaperEq21Printed;

/// One failure case reproduced four ways beside the published figure.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CaseReproduction {
    /// "healthy" or "k1y -30%".
    pub case: String,
    /// What the paper prints (m, rad), DOF order x, y, z, γ, φ, θ.
    pub published: [f64; 6],
    pub consistent_steady: [f64; 6],
    pub consistent_newmark: [f64; 6],
    pub printed_eq21_steady: [f64; 6],
    pub printed_eq21_newmark: [f64; 6],
    /// (DOF name, why it cannot match) for each figure the consistent model does not reproduce.
    pub notes: Vec<(String, String)>,
}

/// The twelve support amplitudes at βz = 89° (m), supports 1–4 × (x, y, z).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SupportReproduction {
    pub direction_deg: [f64; 3],
    pub model_md: [[f64; 3]; SUPPORTS],
    pub consistent: [[f64; 3]; SUPPORTS],
    pub printed_eq21: [[f64; 3]; SUPPORTS],
}

/// One row of the amplitude-change sign table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SignRow {
    pub failure: String,
    /// Computed from the consistent model.
    pub model: String,
    /// The paper's Table 3 reading.
    pub paper: String,
    /// Positions (of 12) where the two disagree.
    pub disagreements: usize,
}

/// Everything `springwatch reproduce` shows.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Reproduction {
    pub newmark_duration_s: f64,
    pub newmark_dt_s: f64,
    pub cases: Vec<CaseReproduction>,
    pub supports: SupportReproduction,
    pub sign_table: Vec<SignRow>,
    /// General notes (MODEL.md "Where the paper is wrong").
    pub notes: Vec<String>,
}

/// Why a reproduction could not be computed.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    #[error(transparent)]
    Singular(#[from] SingularAtSpeed),
    #[error(transparent)]
    Newmark(#[from] crate::newmark::NewmarkError),
}

/// Healthy support amplitudes at βz = 89° as MODEL.md prints them (m).
pub const MODEL_MD_SUPPORTS_BZ89_M: [[f64; 3]; SUPPORTS] = [
    [7.888e-3, 10.203e-3, 0.252e-3],
    [7.888e-3, 5.718e-3, 0.135e-3],
    [7.800e-3, 10.203e-3, 0.252e-3],
    [7.800e-3, 5.718e-3, 0.135e-3],
];

/// Steady amplitudes from a Newmark run from rest: the exciter at its rated point for
/// `duration_s`, amplitudes fitted over the last second.
pub fn newmark_amplitudes(
    model: &ScreenModel,
    op: &OperatingPoint,
    duration_s: f64,
    dt_s: f64,
) -> Result<[f64; 6], crate::newmark::NewmarkError> {
    use crate::harmonic::HarmonicFit;
    let system = crate::system_of(model, op.stiffness_model, &op.stiffness_n_per_m, op.mass_kg);
    let mut n = crate::newmark::Newmark::new(system, dt_s, &nalgebra::Vector6::zeros())?;
    let steps = (duration_s / dt_s).round() as u64;
    let fit_from = steps.saturating_sub((1.0 / dt_s).round() as u64);
    let mut fits = [HarmonicFit::new(); 6];
    for i in 1..=steps {
        let phase = op.speed_rad_s * i as f64 * dt_s;
        n.step(&(model.force_shape * (op.force_n * phase.sin())));
        if i > fit_from {
            for (d, f) in fits.iter_mut().enumerate() {
                f.add(phase, n.displacement()[d]);
            }
        }
    }
    Ok(fits.map(|f| f.amplitude().unwrap_or(f64::NAN)))
}

/// Reproduces the paper's figures side by side (MODEL.md "Reference figures").
pub fn reproduce(screen: &ScreenParams, duration_s: f64, dt_s: f64) -> Result<Reproduction, ReproduceError> {
    let model = ScreenModel::new(screen);
    let k1y = SpringId::new(1, crate::springs::Axis::Y)
        .map(|s| s.index())
        .unwrap_or(1);
    let mut cases = Vec::new();
    for (failed, published) in [(false, PAPER_HEALTHY), (true, PAPER_K1Y_FAILED)] {
        let mut op = OperatingPoint::rated(&model);
        if failed {
            op.stiffness_n_per_m[k1y] = PAPER_FAILED_K1Y_N_PER_M;
        }
        let mut printed = op;
        printed.stiffness_model = StiffnessModel::PaperEq21Printed;
        let notes = (0..6)
            .filter_map(|d| mismatch_note(failed, d).map(|n| (crate::springs::DOF_NAMES[d].to_string(), n.to_string())))
            .collect();
        cases.push(CaseReproduction {
            case: if failed { "k1y -30%".into() } else { "healthy".into() },
            published: published.as_si(),
            consistent_steady: steady_state(&model, &op)?.dof_amplitudes(),
            consistent_newmark: newmark_amplitudes(&model, &op, duration_s, dt_s)?,
            printed_eq21_steady: steady_state(&model, &printed)?.dof_amplitudes(),
            printed_eq21_newmark: newmark_amplitudes(&model, &printed, duration_s, dt_s)?,
            notes,
        });
    }
    let direction_deg = [45.0, 45.0, 89.0];
    let s89 = screen.with_direction_deg(direction_deg);
    let m89 = ScreenModel::new(&s89);
    let op89 = OperatingPoint::rated(&m89);
    let mut printed89 = op89;
    printed89.stiffness_model = StiffnessModel::PaperEq21Printed;
    let supports = SupportReproduction {
        direction_deg,
        model_md: MODEL_MD_SUPPORTS_BZ89_M,
        consistent: steady_state(&m89, &op89)?.support_amplitudes(&m89),
        printed_eq21: steady_state(&m89, &printed89)?.support_amplitudes(&m89),
    };
    let grid = SignTableGrid::default();
    let mut sign_table = Vec::new();
    for f in paper_failure_types() {
        let model_signs = render_signs(&amplitude_change_signs(&s89, &f.springs, &grid)?);
        let disagreements = model_signs
            .chars()
            .zip(f.paper_reading.chars())
            .filter(|(a, b)| a != b)
            .count();
        sign_table.push(SignRow {
            failure: f.name,
            model: model_signs,
            paper: f.paper_reading.to_string(),
            disagreements,
        });
    }
    let notes = vec![
        "The paper's \"peak to peak\" figures are single amplitudes (MODEL.md \"Where the paper is wrong\").".to_string(),
        "Eq 21 as printed is not symmetric (K22 −k4y, K24 +c4k4y, K26 +s4k4y); with its passive rotation and moment r × f it equals the consistent model with the force point mirrored (MODEL.md).".to_string(),
        "Sign table: eq 30 defines AVC = (A0 − A)/A0 but the paper reads the sign of A − A0; its x and z trends cannot come from the linear model: they are exactly zero for y-spring failures (MODEL.md \"Amplitude-change signs\").".to_string(),
    ];
    Ok(Reproduction {
        newmark_duration_s: duration_s,
        newmark_dt_s: dt_s,
        cases,
        supports,
        sign_table,
        notes,
    })
}
