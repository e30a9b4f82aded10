//! The modes check's suspect in words (estimator/README.md "Suspension modes"): for the `modes`
//! health alarm's message, the web view and `springwatch run`'s progress line.

use springwatch_model::{spring_set_name, springs_in_mask};
use springwatch_wire::estimate::{ModesCheck, modes_check};

/// The modes check's suspect as the wire gives it, decoded once for every consumer.
#[derive(Debug, Clone, PartialEq)]
pub struct Suspect {
    /// "k2y", or "k1x+k2x" for a group the estimator sums.
    pub springs: String,
    /// The springs the modes cannot tell from it, by name (the suspect's own left out).
    pub alternatives: Vec<String>,
    /// The relative change that explains the departure, and its σ.
    pub change: f64,
    pub sigma: f64,
}

impl Suspect {
    /// While the modes disagree with the spring estimates, the spring whose change alone
    /// explains their departure. None while they agree, when no one spring explains it, or when
    /// the estimate's figures are not finite, its σ is negative or its springs unknown (a
    /// forged estimate).
    pub fn of(c: &ModesCheck) -> Option<Suspect> {
        let valid = c.suspect_change.is_finite() && c.suspect_sigma.is_finite() && c.suspect_sigma >= 0.0;
        if c.state != modes_check::DISAGREES || !valid {
            return None;
        }
        let suspect = springs_in_mask(c.suspect_springs);
        if suspect.is_empty() {
            return None;
        }
        Some(Suspect {
            springs: spring_set_name(&suspect),
            alternatives: springs_in_mask(c.alternative_springs & !c.suspect_springs)
                .iter()
                .map(|s| s.to_string())
                .collect(),
            change: c.suspect_change,
            sigma: c.suspect_sigma,
        })
    }
}

/// [`Suspect::of`] in words: "k2y -10.2 ± 1.4 % (the modes cannot tell it from k4y)".
pub fn suspect_text(c: &ModesCheck) -> Option<String> {
    let s = Suspect::of(c)?;
    Some(format!(
        "{} {:+.1} ± {:.1} %{}",
        s.springs,
        100.0 * s.change,
        100.0 * s.sigma,
        if s.alternatives.is_empty() {
            String::new()
        } else {
            format!(" (the modes cannot tell it from {})", s.alternatives.join(", "))
        }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_suspect_and_what_the_modes_cannot_tell_from_it() {
        let mut c = ModesCheck {
            state: modes_check::DISAGREES,
            suspect_springs: 1 << 4,
            alternative_springs: 1 << 10,
            suspect_change: -0.1018,
            suspect_sigma: 0.0144,
            ..ModesCheck::default()
        };
        assert_eq!(
            suspect_text(&c).as_deref(),
            Some("k2y -10.2 ± 1.4 % (the modes cannot tell it from k4y)")
        );
        c.alternative_springs = 0;
        assert_eq!(suspect_text(&c).as_deref(), Some("k2y -10.2 ± 1.4 %"));
        c.suspect_change = f64::NAN;
        assert_eq!(suspect_text(&c), None, "a forged NaN");
        c.suspect_change = -0.1;
        c.suspect_sigma = -0.01;
        assert_eq!(suspect_text(&c), None, "a forged negative σ");
        c.suspect_sigma = 0.014;
        c.suspect_change = -0.1;
        c.suspect_springs = 1 << 20;
        assert_eq!(suspect_text(&c), None, "no such spring");
        c.suspect_springs = 1 << 4;
        c.state = modes_check::AGREES;
        assert_eq!(suspect_text(&c), None);
    }
}
