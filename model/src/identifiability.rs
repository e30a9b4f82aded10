//! What any data can tell about the springs (MODEL.md "What can be identified"), derived from
//! the information the stiffness matrix carries on them rather than from coincidences of
//! geometry.
//!
//! K = Σ k_j·g_j·g_jᵀ is all the springs put into the equations of motion, so data determine
//! the stiffnesses exactly as far as K determines them. A spring group's share of K,
//! B_g = ∂K/∂θ_g for θ = k / k_nominal, is a point in the space of symmetric 6×6 matrices; where
//! those points are linearly (nearly) dependent, some direction of θ moves K (almost) not at all.
//! Two coincident lines are one such case (they are one group, `spring_groups`); two lines a few
//! centimetres apart are another; four parallel springs in one plane, no two coincident, are a
//! third (a planar parallel set puts only Σk, Σk·d and Σk·d² into K: three numbers for four
//! springs).
//!
//! The measure: the information matrix I_gh = ⟨B_g, B_h⟩ (Frobenius, moments weighed against
//! forces by the rms support distance so that it does not depend on the screen's size),
//! normalised to R = D^(-1/2)·I·D^(-1/2), D = diag(I). An eigenvalue λ of R is the information
//! on its direction relative to a spring group alone (for two lines at separation s, the
//! difference's λ is s²). Directions with λ below [`MIN_RELATIVE_INFORMATION`] are left open;
//! the groups they join are published as one combination, their sum.

use nalgebra::{DMatrix, Matrix6, SymmetricEigen, Vector6};

use crate::matrices::ScreenModel;
use crate::springs::{SUPPORTS, SpringId};

/// A direction of the spring groups that K carries less information on than this, relative to a
/// group alone, is left open: it is determined more than 1/√0.1 ≈ 3.2× worse than the groups'
/// own scale, and its value would rest on centimetres of support geometry and the method's
/// systematic error rather than on the data (issue 13: two x-springs 6 cm apart in z' and 7 cm in
/// y', at λ ≈ 0.0003, were split 1.5 % wrongly with σ 0.33 %, their sum right to 0.2 %).
///
/// The cut sits in a wide gap. On the paper's screen the least determined direction, the k_iy's
/// twist, is at 0.46. Over 340 random plausible screens (`springwatch_producer::random_screen`,
/// draws 101–140 and 1000–1299) the open directions, the would-be-coplanar x and z pairs, are at
/// 0.049 and below, and every other direction at 0.354 and above.
pub const MIN_RELATIVE_INFORMATION: f64 = 0.1;

/// Two groups are joined when the open directions' projector couples them by more than this
/// (|P_gh|; two groups that share one open direction alone have |P_gh| = ½). Over the screens of
/// [`MIN_RELATIVE_INFORMATION`] the groups joined are coupled at 0.49 and above and the others
/// at 0.076 and below.
const MIN_COUPLING: f64 = 0.2;

/// A sum with less relative information than this is one K does not determine at all, for any
/// data: an exactly open direction moves it (four coplanar parallel springs' pairs). Only
/// rounding separates it from 0. The sums of near-coincident pairs on the random screens of
/// [`MIN_RELATIVE_INFORMATION`] are at 5·10⁻⁵ to 1.8 (median 0.12) in this isotropic measure of
/// K, and the data determine them (README.md "Any screen"): what the data carry is anisotropic in
/// K, so below that this measure does not decide, the estimate's σ does.
const STRUCTURALLY_OPEN: f64 = 1e-9;

/// What K carries about the spring groups.
#[derive(Debug, Clone)]
pub struct SpringInformation {
    /// The spring groups (`ScreenModel::spring_groups`): the coordinates of the directions.
    pub groups: Vec<Vec<SpringId>>,
    /// The open directions, least determined first: (relative information λ, direction over the
    /// groups in θ = k / k_nominal, unit length).
    pub open: Vec<(f64, Vec<f64>)>,
    /// The relative information of the least determined direction that is not open (∞ if every
    /// direction is open, which no screen with a spring has).
    pub least_determined: f64,
    /// R's eigenvalues and unit eigenvectors, in the normalised coordinates φ_g = √I_gg·θ_g.
    eigenvalues: Vec<f64>,
    eigenvectors: DMatrix<f64>,
    /// √I_gg per group.
    scale: Vec<f64>,
    /// Σ k_nominal of each group, N/m.
    nominal_n_per_m: Vec<f64>,
}

impl SpringInformation {
    /// The combinations of groups to publish, each as its springs, in order of their first
    /// spring. The groups the open directions couple (by more than `MIN_COUPLING`) are joined
    /// first; then a set whose sum K does not determine at all
    /// ([`SpringInformation::sum_information`] below `STRUCTURALLY_OPEN`) is joined with the
    /// set that determines the joint sum best, until every sum is one that data can determine.
    /// How well the data at hand determine it is then their σ's to say.
    pub fn combinations(&self) -> Vec<Vec<SpringId>> {
        let n = self.groups.len();
        let mut projector = DMatrix::<f64>::zeros(n, n);
        for (k, &lambda) in self.eigenvalues.iter().enumerate() {
            if lambda < MIN_RELATIVE_INFORMATION {
                let v = self.eigenvectors.column(k);
                projector += v * v.transpose();
            }
        }
        // Sets of group indices.
        let mut sets: Vec<Vec<usize>> = (0..n).map(|g| vec![g]).collect();
        let coupled = |a: &[usize], b: &[usize]| {
            a.iter()
                .any(|&g| b.iter().any(|&h| projector[(g, h)].abs() > MIN_COUPLING))
        };
        while let Some((a, b)) = (0..sets.len())
            .flat_map(|a| (a + 1..sets.len()).map(move |b| (a, b)))
            .find(|&(a, b)| coupled(&sets[a], &sets[b]))
        {
            let joined = sets.remove(b);
            sets[a].extend(joined);
        }
        while sets.len() > 1 {
            let Some(a) = sets.iter().position(|s| self.sum_information(s) < STRUCTURALLY_OPEN) else {
                break;
            };
            let best = (0..sets.len())
                .filter(|&b| b != a)
                .map(|b| {
                    let mut joint = sets[a].clone();
                    joint.extend(&sets[b]);
                    (b, self.sum_information(&joint))
                })
                .max_by(|x, y| x.1.total_cmp(&y.1));
            let Some((b, _)) = best else { break };
            let joined = sets.remove(b);
            let a = if b < a { a - 1 } else { a };
            sets[a].extend(joined);
        }
        let mut out: Vec<Vec<SpringId>> = sets
            .iter()
            .map(|set| {
                let mut springs: Vec<SpringId> = set.iter().flat_map(|&g| self.groups[g].iter().copied()).collect();
                springs.sort_by_key(|s| s.index());
                springs
            })
            .collect();
        out.sort_by_key(|s| s[0].index());
        out
    }

    /// The information K carries on the sum of stiffness Σk over the groups `set` (indices into
    /// `groups`), relative to a group alone, with every other group unknown too:
    /// |u|² / uᵀR⁻¹u for the sum's gradient u in the normalised coordinates. 1 for a group that
    /// nothing confounds, 0 for a sum that an exactly open direction moves.
    pub fn sum_information(&self, set: &[usize]) -> f64 {
        let n = self.groups.len();
        // Σk = Σ_g k_g,nominal·θ_g: in φ_g = √I_gg·θ_g its gradient is k_g,nominal / √I_gg.
        let u: Vec<f64> = (0..n)
            .map(|g| {
                if set.contains(&g) {
                    self.nominal_n_per_m[g] / self.scale[g]
                } else {
                    0.0
                }
            })
            .collect();
        let norm2: f64 = u.iter().map(|x| x * x).sum();
        if norm2 == 0.0 {
            return 0.0;
        }
        let quad: f64 = self
            .eigenvalues
            .iter()
            .enumerate()
            .map(|(k, &lambda)| {
                let along: f64 = (0..n).map(|g| self.eigenvectors[(g, k)] * u[g]).sum();
                along * along / lambda.max(1e-15)
            })
            .sum();
        norm2 / quad
    }

    /// The open directions for people, least determined first: (λ, "k1x − 0.89·k2x − k3x +
    /// 0.89·k4x"), each scaled so that its largest term is 1 and terms under a tenth of it left
    /// out; a group of several springs in parentheses.
    pub fn open_named(&self) -> Vec<(f64, String)> {
        self.open
            .iter()
            .map(|(lambda, direction)| {
                let largest = direction.iter().fold(0.0f64, |m, x| m.max(x.abs()));
                let sign = direction
                    .iter()
                    .find(|x| x.abs() == largest)
                    .map_or(1.0, |x| x.signum());
                let mut text = String::new();
                for (g, &x) in direction.iter().enumerate() {
                    let c = sign * x / largest;
                    if c.abs() < 0.1 {
                        continue;
                    }
                    let name = crate::springs::spring_set_name(&self.groups[g]);
                    let name = if self.groups[g].len() > 1 {
                        format!("({name})")
                    } else {
                        name
                    };
                    let op = match (text.is_empty(), c < 0.0) {
                        (true, false) => "",
                        (true, true) => "−",
                        (false, false) => " + ",
                        (false, true) => " − ",
                    };
                    let size = if (c.abs() - 1.0).abs() < 0.005 {
                        String::new()
                    } else {
                        format!("{:.2}·", c.abs())
                    };
                    text += &format!("{op}{size}{name}");
                }
                (*lambda, text)
            })
            .collect()
    }

    /// [`SpringInformation::sum_information`] of the groups holding `springs`.
    pub fn sum_information_of(&self, springs: &[SpringId]) -> f64 {
        let set: Vec<usize> = (0..self.groups.len())
            .filter(|&g| self.groups[g].iter().any(|s| springs.contains(s)))
            .collect();
        self.sum_information(&set)
    }
}

impl ScreenModel {
    /// Springs no data can tell apart: those whose lines of action coincide (g_j ∥ g_l) enter K
    /// with the same g·gᵀ, so only their sum is identifiable (MODEL.md "What can be
    /// identified"). Groups in order of their first spring; springs with zero nominal
    /// stiffness are left out. The estimator's parameters.
    pub fn spring_groups(&self) -> Vec<Vec<SpringId>> {
        let mut groups: Vec<Vec<SpringId>> = Vec::new();
        for s in SpringId::all() {
            if self.nominal_stiffness_n_per_m[s.index()] <= 0.0 {
                continue;
            }
            let g = &self.spring_lines[s.index()];
            match groups
                .iter_mut()
                .find(|grp| collinear(&self.spring_lines[grp[0].index()], g))
            {
                Some(grp) => grp.push(s),
                None => groups.push(vec![s]),
            }
        }
        groups
    }

    /// What K carries about the spring groups, and the directions it leaves open (the module's
    /// comment). Not for a hot path: it allocates and solves an eigenproblem.
    pub fn spring_information(&self) -> SpringInformation {
        let groups = self.spring_groups();
        let n = groups.len();
        let shares: Vec<Matrix6<f64>> = groups
            .iter()
            .map(|members| {
                members
                    .iter()
                    .map(|s| {
                        let g = self.weigh_moments(&self.spring_lines[s.index()]);
                        g * g.transpose() * self.nominal_stiffness_n_per_m[s.index()]
                    })
                    .sum()
            })
            .collect();
        let scale: Vec<f64> = shares.iter().map(|b| b.norm().max(f64::MIN_POSITIVE)).collect();
        let r = DMatrix::from_fn(n, n, |a, b| shares[a].dot(&shares[b]) / (scale[a] * scale[b]));
        let eigen = SymmetricEigen::new(r);
        let mut open: Vec<(f64, Vec<f64>)> = Vec::new();
        let mut least_determined = f64::INFINITY;
        for (k, &lambda) in eigen.eigenvalues.iter().enumerate() {
            if lambda < MIN_RELATIVE_INFORMATION {
                // Back to θ: θ_g = φ_g / √I_gg.
                let v = eigen.eigenvectors.column(k);
                let theta: Vec<f64> = (0..n).map(|g| v[g] / scale[g]).collect();
                let norm = theta.iter().map(|x| x * x).sum::<f64>().sqrt();
                open.push((lambda.max(0.0), theta.iter().map(|x| x / norm).collect()));
            } else {
                least_determined = least_determined.min(lambda);
            }
        }
        open.sort_by(|a, b| a.0.total_cmp(&b.0));
        let nominal_n_per_m = groups
            .iter()
            .map(|members| members.iter().map(|s| self.nominal_stiffness_n_per_m[s.index()]).sum())
            .collect();
        SpringInformation {
            groups,
            open,
            least_determined,
            eigenvalues: eigen.eigenvalues.iter().copied().collect(),
            eigenvectors: eigen.eigenvectors,
            scale,
            nominal_n_per_m,
        }
    }

    /// What the estimator publishes and the alarm judges: the spring groups, with the groups the
    /// open directions of K join published as one combination, their sum
    /// ([`ScreenModel::spring_information`]). In order of their first spring; on the paper's
    /// screen they are its eight groups.
    pub fn spring_combinations(&self) -> Vec<Vec<SpringId>> {
        self.spring_information().combinations()
    }

    /// How far apart two springs' lines of action are, as the sine of the angle between them
    /// with moments weighed against forces by the rms support distance (so the measure does not
    /// depend on the screen's size): 0 for coincident lines, 1 for orthogonal ones. The data
    /// determine the difference of the two stiffnesses about 1/separation times worse than
    /// their sum, if no third spring is involved (the open directions of
    /// [`ScreenModel::spring_information`] are the general measure: their λ is separation² for
    /// two lines alone).
    pub fn line_separation(&self, a: SpringId, b: SpringId) -> f64 {
        let (ga, gb) = (
            self.weigh_moments(&self.spring_lines[a.index()]),
            self.weigh_moments(&self.spring_lines[b.index()]),
        );
        let (na, nb) = (ga.norm(), gb.norm());
        if na == 0.0 || nb == 0.0 {
            return 1.0;
        }
        let cos = (ga.dot(&gb) / (na * nb)).abs().min(1.0);
        (1.0 - cos * cos).sqrt()
    }

    /// A line of action with its moment part divided by the rms support distance.
    fn weigh_moments(&self, g: &Vector6<f64>) -> Vector6<f64> {
        let arm = (self.support_positions_m.iter().map(|p| p.norm_squared()).sum::<f64>() / SUPPORTS as f64)
            .sqrt()
            .max(1e-9);
        Vector6::new(g[0], g[1], g[2], g[3] / arm, g[4] / arm, g[5] / arm)
    }
}

/// Exactly coincident lines of action (the same g·gᵀ up to scale).
fn collinear(a: &Vector6<f64>, b: &Vector6<f64>) -> bool {
    let (na, nb) = (a.norm(), b.norm());
    na > 0.0 && nb > 0.0 && (a.dot(b) / (na * nb)).abs() > 1.0 - 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::ScreenParams;

    /// The names of the combinations of more than one spring.
    fn joined_names(m: &ScreenModel) -> Vec<String> {
        m.spring_combinations()
            .iter()
            .filter(|g| g.len() > 1)
            .map(|g| crate::springs::spring_set_name(g))
            .collect()
    }

    /// The paper's screen: the four coincident pairs are its only groups and K leaves no
    /// direction of them open, so the combinations are its eight groups.
    #[test]
    fn on_the_papers_screen_nothing_is_left_open() {
        let m = ScreenModel::new(&ScreenParams::slk3661w());
        let info = m.spring_information();
        assert!(info.open.is_empty(), "open: {:?}", info.open);
        eprintln!("least determined direction: λ = {:.3}", info.least_determined);
        assert!(info.least_determined > 0.4, "{}", info.least_determined);
        assert_eq!(m.spring_groups(), m.spring_combinations());
        let names = joined_names(&m);
        assert_eq!(names, ["k1x+k2x", "k1z+k3z", "k2z+k4z", "k3x+k4x"]);
    }

    /// The paper's screen with its supports moved: 1 and 3 at z' = ±1.6 m, 2 and 4 at ±1.8 m
    /// (the feed end narrower), all in the plane y' = 0.
    fn trapezoid() -> ScreenModel {
        let text = crate::params::SLK3661W_TOML
            .replace("position_m = [-2.4, 0.0, 1.8]", "position_m = [-2.4, 0.0, 1.6]")
            .replace("position_m = [-2.4, 0.0, -1.8]", "position_m = [-2.4, 0.0, -1.6]");
        ScreenModel::new(&ScreenParams::from_toml_str(&text, "trapezoid").expect("valid screen"))
    }

    /// Four parallel x springs in one plane, no two on one line: K holds Σk, Σk·z' and Σk·z'²
    /// of them, three numbers for four springs. Pairs alone would publish k1x+k2x and k3x+k4x
    /// (each pair's lines are 0.05 apart), sums that K does not determine; the information
    /// publishes the four together, whose sum it does.
    #[test]
    fn four_coplanar_parallel_springs_are_one_combination() {
        let m = trapezoid();
        let x = |support| SpringId::new(support, crate::springs::Axis::X).expect("a support");
        let (k1x, k2x, k3x, k4x) = (x(1), x(2), x(3), x(4));
        assert!(m.line_separation(k1x, k2x) < 0.1 && m.line_separation(k3x, k4x) < 0.1);
        assert!(m.line_separation(k1x, k3x) > 0.5);
        let info = m.spring_information();
        // One direction exactly open (the planar set), one nearly (the split within a side).
        assert_eq!(info.open.len(), 2, "{:?}", info.open);
        assert!(info.open[0].0 < 1e-12, "{:?}", info.open);
        let names = joined_names(&m);
        assert_eq!(names, ["k1x+k2x+k3x+k4x", "k1z+k3z", "k2z+k4z"]);
        let named = info.open_named();
        assert!(named[0].1.contains("k1x") && named[0].1.contains("k4x"), "{named:?}");
        // The four's sum is determined as well as a spring alone; a side's pair is not at all.
        let all = info.sum_information_of(&[k1x, k2x, k3x, k4x]);
        assert!(all > 0.5, "information on k1x+k2x+k3x+k4x: {all}");
        let side = info.sum_information_of(&[k1x, k2x]);
        assert!(side < 1e-6, "information on k1x+k2x: {side}");
    }

    /// Every combination the information forms is a sum K determines.
    #[test]
    fn every_combination_is_a_determined_sum() {
        for m in [ScreenModel::new(&ScreenParams::slk3661w()), trapezoid()] {
            let info = m.spring_information();
            for c in info.combinations() {
                let lambda = info.sum_information_of(&c);
                let name = crate::springs::spring_set_name(&c);
                assert!(lambda >= STRUCTURALLY_OPEN, "{name}: {lambda}");
            }
        }
    }
}
