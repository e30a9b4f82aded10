//! What the estimator publishes: combinations of its spring groups (estimator/README.md
//! "Identifiability"). The tracker estimates every group the data could in principle tell apart.
//! Groups joined by a direction that K carries little information on
//! (`ScreenModel::spring_combinations`, from `ScreenModel::spring_information`) are determined far
//! better as a sum than apart, so only the sum is published and judged. Its value and σ come from the joint posterior (the weights
//! below and the covariance), so a wrong split between the members does not reach it.

use springwatch_model::{ScreenModel, SpringId};

use crate::layout::ParamLayout;

/// One published stiffness: a sum of spring groups.
#[derive(Debug, Clone, PartialEq)]
pub struct Combination {
    pub members: Vec<SpringId>,
    /// "k1y", "k1x+k2x", "k1z+k2z+k3z".
    pub name: String,
    /// Σ nominal stiffness of the members, N/m.
    pub nominal_n_per_m: f64,
    /// The groups it sums, each with its weight: the group's nominal over the combination's, so
    /// that θ_combination = Σ weight·θ_group in the parameters' relative units.
    pub params: Vec<(usize, f64)>,
}

/// The published combinations of `layout`'s groups, in order of their first spring (on the
/// paper's screen: its eight groups, each alone with weight 1).
pub fn combinations(model: &ScreenModel, layout: &ParamLayout) -> Vec<Combination> {
    model
        .spring_combinations()
        .into_iter()
        .map(|members| {
            let nominal_n_per_m: f64 = members.iter().map(|s| model.nominal_stiffness_n_per_m[s.index()]).sum();
            let mut params: Vec<(usize, f64)> = Vec::new();
            for s in &members {
                if let Some(g) = layout.spring_group[s.index()]
                    && !params.iter().any(|(p, _)| *p == g)
                {
                    params.push((g, layout.groups[g].nominal_n_per_m / nominal_n_per_m));
                }
            }
            // One group alone: exactly 1, so its arithmetic is that of the group itself.
            if let [(_, w)] = params.as_mut_slice() {
                *w = 1.0;
            }
            Combination {
                name: springwatch_model::spring_set_name(&members),
                members,
                nominal_n_per_m,
                params,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use springwatch_model::ScreenParams;

    #[test]
    fn on_the_papers_screen_the_combinations_are_its_groups() {
        let m = ScreenModel::new(&ScreenParams::slk3661w());
        let l = ParamLayout::new(&m);
        let c = combinations(&m, &l);
        assert_eq!(c.len(), l.groups.len());
        for (i, (c, g)) in c.iter().zip(&l.groups).enumerate() {
            assert_eq!(c.name, g.name);
            assert_eq!(c.params, [(i, 1.0)]);
        }
    }

    /// A support a few cm off the body plane splits the x groups into springs the tracker
    /// estimates apart, but they are published as their sum; far off the plane they stand alone.
    #[test]
    fn nearly_coincident_springs_are_published_as_their_sum() {
        let mut p = ScreenParams::slk3661w();
        p.supports[1].position_m[1] = -0.08;
        let m = ScreenModel::new(&p);
        let l = ParamLayout::new(&m);
        assert!(l.groups.iter().any(|g| g.name == "k1x") && l.groups.iter().any(|g| g.name == "k2x"));
        let c = combinations(&m, &l);
        let pair = c.iter().find(|c| c.name == "k1x+k2x").expect("k1x+k2x published");
        assert_eq!(pair.params.len(), 2);
        assert!((pair.params.iter().map(|(_, w)| w).sum::<f64>() - 1.0).abs() < 1e-12);
        p.supports[1].position_m[1] = -1.5;
        let m = ScreenModel::new(&p);
        let c = combinations(&m, &ParamLayout::new(&m));
        assert!(c.iter().any(|c| c.name == "k1x") && c.iter().any(|c| c.name == "k2x"));
    }
}
