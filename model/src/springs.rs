//! Names of the twelve springs and the twelve accelerometer channels.
//!
//! Both are "support i (1..4) × axis (x, y, z)"; index = 3·(i − 1) + axis, the order used
//! everywhere (stiffness arrays, sensor frames, estimates): k1x k1y k1z k2x … k4z and
//! 1x 1y 1z 2x … 4z.

use std::fmt;
use std::str::FromStr;

/// Number of elastic supports of the screen (MODEL.md "Body, frames, degrees of freedom").
pub const SUPPORTS: usize = 4;
/// Springs: three perpendicular ones per support.
pub const SPRINGS: usize = 12;
/// Accelerometer channels: one triaxial sensor per support.
pub const CHANNELS: usize = 12;
/// Rigid-body degrees of freedom `q = [x, y, z, γ, φ, θ]`.
pub const DOF: usize = 6;

/// Body-frame axis; y is vertical (load-bearing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Axis {
    X = 0,
    Y = 1,
    Z = 2,
}

impl Axis {
    pub const ALL: [Axis; 3] = [Axis::X, Axis::Y, Axis::Z];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn letter(self) -> char {
        match self {
            Axis::X => 'x',
            Axis::Y => 'y',
            Axis::Z => 'z',
        }
    }

    fn from_letter(c: char) -> Option<Axis> {
        match c {
            'x' | 'X' => Some(Axis::X),
            'y' | 'Y' => Some(Axis::Y),
            'z' | 'Z' => Some(Axis::Z),
            _ => None,
        }
    }
}

/// A spring or channel name that is not `k1x`..`k4z` / `1x`..`4z`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{given}` is not a {what} name (expected {expected})")]
pub struct BadName {
    pub given: String,
    pub what: &'static str,
    pub expected: &'static str,
}

fn parse_support_axis(s: &str) -> Option<(usize, Axis)> {
    let mut chars = s.chars();
    let support = chars.next()?.to_digit(10)? as usize;
    let axis = Axis::from_letter(chars.next()?)?;
    if chars.next().is_some() || !(1..=SUPPORTS).contains(&support) {
        return None;
    }
    Some((support, axis))
}

/// The part of a name after its prefix (any of `prefixes`; none to strip when empty).
fn strip_name_prefix<'a>(s: &'a str, prefixes: &[char]) -> Option<&'a str> {
    if prefixes.is_empty() {
        Some(s)
    } else {
        s.strip_prefix(prefixes)
    }
}

/// The shared implementation of the "support i (1..4) × axis" identifiers ([`SpringId`],
/// [`ChannelId`]): constructors, index, support, axis, and the name (`Display`/`FromStr`)
/// `{prefix}{support}{axis}`. `accepted` are the prefixes a parsed name may start with.
macro_rules! support_axis_id {
    ($id:ident, count: $count:expr, prefix: $prefix:literal, accepted: $accepted:expr, what: $what:literal, expected: $expected:literal) => {
        impl $id {
            /// `support` is 1-based (1..=4), as in the paper and on the plant.
            pub fn new(support: usize, axis: Axis) -> Option<$id> {
                (1..=SUPPORTS)
                    .contains(&support)
                    .then(|| $id(((support - 1) * 3 + axis.index()) as u8))
            }

            pub fn from_index(index: usize) -> Option<$id> {
                (index < $count).then_some($id(index as u8))
            }

            pub fn all() -> impl Iterator<Item = $id> {
                (0..$count as u8).map($id)
            }

            pub fn index(self) -> usize {
                self.0 as usize
            }

            /// 1-based support number.
            pub fn support(self) -> usize {
                self.0 as usize / 3 + 1
            }

            pub fn axis(self) -> Axis {
                Axis::ALL[self.0 as usize % 3]
            }
        }

        impl fmt::Display for $id {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}{}{}", $prefix, self.support(), self.axis().letter())
            }
        }

        impl FromStr for $id {
            type Err = BadName;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                strip_name_prefix(s, $accepted)
                    .and_then(parse_support_axis)
                    .and_then(|(support, axis)| $id::new(support, axis))
                    .ok_or_else(|| BadName {
                        given: s.to_string(),
                        what: $what,
                        expected: $expected,
                    })
            }
        }
    };
}

/// One spring, `k{support}{axis}`: `SpringId::new(1, Axis::Y)` is `k1y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SpringId(u8);

support_axis_id!(SpringId, count: SPRINGS, prefix: "k", accepted: &['k', 'K'], what: "spring", expected: "k1x..k4z");

/// The name of a set of springs, as published and alarmed: "k1y", "k1x+k2x".
pub fn spring_set_name(springs: &[SpringId]) -> String {
    springs.iter().map(|s| s.to_string()).collect::<Vec<_>>().join("+")
}

/// The springs of a bitmask (bit = spring index), as an estimate's `group_members` gives them.
pub fn springs_in_mask(mask: u32) -> Vec<SpringId> {
    (0..SPRINGS)
        .filter(|&j| mask & (1 << j) != 0)
        .filter_map(SpringId::from_index)
        .collect()
}

impl SpringId {
    /// The four vertical springs k1y..k4y.
    pub fn vertical() -> impl Iterator<Item = SpringId> {
        (0..SUPPORTS as u8).map(|i| SpringId(i * 3 + 1))
    }
}

/// One accelerometer channel, `{support}{axis}`: `2y` is support 2, vertical.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(u8);

support_axis_id!(ChannelId, count: CHANNELS, prefix: "", accepted: &[], what: "channel", expected: "1x..4z");

/// Names of the rigid-body degrees of freedom, in `q` order.
pub const DOF_NAMES: [&str; DOF] = ["x", "y", "z", "gamma", "phi", "theta"];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spring_names_round_trip() {
        for s in SpringId::all() {
            let name = s.to_string();
            assert_eq!(name.parse::<SpringId>(), Ok(s));
        }
        assert_eq!(SpringId::all().nth(4).map(|s| s.to_string()), Some("k2y".to_string()));
        assert!("k5y".parse::<SpringId>().is_err());
        assert!("k1w".parse::<SpringId>().is_err());
        assert!("k1yy".parse::<SpringId>().is_err());
        assert!("1y".parse::<SpringId>().is_err());
    }

    #[test]
    fn channel_names_round_trip() {
        for c in ChannelId::all() {
            assert_eq!(c.to_string().parse::<ChannelId>(), Ok(c));
        }
        assert_eq!("2y".parse::<ChannelId>().map(|c| c.index()), Ok(4));
        assert!("0x".parse::<ChannelId>().is_err());
    }

    #[test]
    fn names_and_errors_are_as_before() {
        assert_eq!("K3z".parse::<SpringId>().map(|s| s.to_string()), Ok("k3z".to_string()));
        assert_eq!(
            "k5y".parse::<SpringId>().map_err(|e| e.to_string()),
            Err("`k5y` is not a spring name (expected k1x..k4z)".to_string())
        );
        assert_eq!(
            "k2y".parse::<ChannelId>().map_err(|e| e.to_string()),
            Err("`k2y` is not a channel name (expected 1x..4z)".to_string())
        );
        assert_eq!(ChannelId::from_index(12), None);
        assert_eq!(
            SpringId::from_index(11).map(|s| (s.support(), s.axis())),
            Some((4, Axis::Z))
        );
        assert_eq!(
            ChannelId::new(3, Axis::X).map(|c| c.to_string()),
            Some("3x".to_string())
        );
    }

    #[test]
    fn vertical_springs_are_k_iy() {
        let names: Vec<String> = SpringId::vertical().map(|s| s.to_string()).collect();
        assert_eq!(names, ["k1y", "k2y", "k3y", "k4y"]);
    }
}
