//! Every rule of the screen file gives an error that names the key (one test per rule).

use springwatch_model::params::SLK3661W_TOML;
use springwatch_model::{ConfigError, ScreenParams};

fn load(text: &str) -> Result<ScreenParams, ConfigError> {
    ScreenParams::from_toml_str(text, "test.toml")
}

/// Replaces the first occurrence of `from` (which must exist) in the paper's file.
fn edited(from: &str, to: &str) -> String {
    assert!(SLK3661W_TOML.contains(from), "{from} not in the screen file");
    SLK3661W_TOML.replacen(from, to, 1)
}

fn assert_names(text: &str, key: &str) {
    match load(text) {
        Ok(_) => panic!("accepted a file that should fail at {key}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(
                e.keys().iter().any(|k| k == key) && msg.contains(key),
                "error does not name {key}: {msg}"
            );
        }
    }
}

#[test]
fn the_paper_screen_loads() {
    let p = load(SLK3661W_TOML).expect("valid");
    assert_eq!(p.name, "slk3661w");
    assert_eq!(p.body.mass_kg, 18900.0);
    assert_eq!(p.supports[1].stiffness_n_per_m[1], 1242400.0);
}

#[test]
fn non_positive_mass() {
    assert_names(&edited("mass_kg = 18900.0", "mass_kg = 0.0"), "body.mass_kg");
    assert_names(&edited("mass_kg = 18900.0", "mass_kg = -5.0"), "body.mass_kg");
}

#[test]
fn non_positive_inertia() {
    assert_names(
        &edited("[35200.0, 30650.0, 32600.0]", "[35200.0, -1.0, 32600.0]"),
        "body.inertia_kg_m2[1]",
    );
}

#[test]
fn negative_stiffness() {
    assert_names(
        &edited("[353010.0, 931800.0, 353010.0]", "[353010.0, -931800.0, 353010.0]"),
        "support[0].stiffness_n_per_m[1]",
    );
}

#[test]
fn non_finite_stiffness() {
    assert_names(
        &edited("[353010.0, 931800.0, 353010.0]", "[nan, 931800.0, 353010.0]"),
        "support[0].stiffness_n_per_m[0]",
    );
    assert_names(
        &edited("[353010.0, 931800.0, 353010.0]", "[353010.0, 931800.0, inf]"),
        "support[0].stiffness_n_per_m[2]",
    );
}

#[test]
fn other_than_four_supports() {
    let three = SLK3661W_TOML.replacen(
        "[[support]]\nposition_m = [2.4, 0.0, -1.8]\nstiffness_n_per_m = [470680.0, 1242400.0, 470680.0]\n",
        "",
        1,
    );
    assert_ne!(three, SLK3661W_TOML);
    assert_names(&three, "support");
}

#[test]
fn zero_force_direction() {
    assert_names(
        &edited(
            "direction_deg = [45.0, 45.0, 90.0]",
            "direction_deg = [90.0, 90.0, 90.0]",
        ),
        "exciter.direction_deg",
    );
}

#[test]
fn direction_angle_out_of_range() {
    assert_names(
        &edited(
            "direction_deg = [45.0, 45.0, 90.0]",
            "direction_deg = [45.0, 200.0, 90.0]",
        ),
        "exciter.direction_deg[1]",
    );
}

#[test]
fn non_positive_force_and_speed() {
    assert_names(&edited("force_n = 1.8e6", "force_n = 0.0"), "exciter.force_n");
    assert_names(
        &edited("speed_rad_s = 93.12", "speed_rad_s = -93.12"),
        "exciter.speed_rad_s",
    );
}

#[test]
fn non_finite_position() {
    assert_names(
        &edited("position_m = [-2.4, 0.0, 1.8]", "position_m = [-2.4, nan, 1.8]"),
        "support[0].position_m[1]",
    );
    assert_names(
        &edited("point_m = [-0.2, 0.0, 0.0]", "point_m = [inf, 0.0, 0.0]"),
        "exciter.point_m[0]",
    );
}

#[test]
fn negative_damping() {
    assert_names(&edited("alpha = 0.02", "alpha = -0.02"), "damping.alpha");
    assert_names(&edited("beta = 0.02", "beta = -1.0"), "damping.beta");
}

#[test]
fn unknown_key() {
    assert_names(
        &edited("mass_kg = 18900.0", "mass_kg = 18900.0\nmas_kg = 1.0"),
        "body.mas_kg",
    );
}

#[test]
fn wrong_type_and_length() {
    assert_names(&edited("mass_kg = 18900.0", "mass_kg = \"heavy\""), "body.mass_kg");
    assert_names(
        &edited("[35200.0, 30650.0, 32600.0]", "[35200.0, 30650.0]"),
        "body.inertia_kg_m2",
    );
}

/// A fixed-length array with extra elements is refused, not read from its first three (issue 14).
#[test]
fn extra_array_elements() {
    assert_names(
        &edited("[35200.0, 30650.0, 32600.0]", "[35200.0, 30650.0, 32600.0, 99.0]"),
        "body.inertia_kg_m2",
    );
    assert_names(
        &edited(
            "[35200.0, 30650.0, 32600.0]",
            "[35200.0, 30650.0, 32600.0, 99, \"junk\", true]",
        ),
        "body.inertia_kg_m2[4]",
    );
    assert_names(
        &edited("position_m = [-2.4, 0.0, 1.8]", "position_m = [-2.4, 0.0, 1.8, 0.0]"),
        "support[0].position_m",
    );
}

#[test]
fn missing_section() {
    let no_damping = SLK3661W_TOML.replacen("[damping]", "[dampingx]", 1);
    assert!(load(&no_damping).is_err());
}

#[test]
fn every_problem_is_reported_at_once() {
    let text = edited("mass_kg = 18900.0", "mass_kg = -1.0").replacen("alpha = 0.02", "alpha = -1.0", 1);
    let keys = load(&text).expect_err("invalid").keys();
    assert!(
        keys.contains(&"body.mass_kg".to_string()) && keys.contains(&"damping.alpha".to_string()),
        "{keys:?}"
    );
}

#[test]
fn malformed_toml_is_an_error_not_a_panic() {
    for text in ["", "[[[", "body = 3", "\u{0}", "[body]\nmass_kg = 1e999"] {
        assert!(load(text).is_err(), "{text:?}");
    }
}

mod no_panic {
    use super::*;
    use proptest::prelude::*;
    use springwatch_model::{OperatingPoint, ScreenModel, steady_state};

    /// Every number of the paper's file, as (start, end) byte ranges.
    fn numbers() -> Vec<(usize, usize)> {
        let b = SLK3661W_TOML.as_bytes();
        let mut out = Vec::new();
        let mut i = 0;
        while i < b.len() {
            if b[i] == b'#' {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            } else if b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_alphanumeric() && b[i - 1] != b'_') {
                let s = if i > 0 && b[i - 1] == b'-' { i - 1 } else { i };
                while i < b.len() && (b[i].is_ascii_digit() || b".eE+-".contains(&b[i])) {
                    i += 1;
                }
                out.push((s, i));
            } else {
                i += 1;
            }
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// Any value in any numeric key, and any truncation: an error or a valid screen whose
        /// model and steady state build — never a panic.
        #[test]
        fn any_value_in_any_key_is_an_error_or_a_usable_screen(
            which in 0usize..1000,
            value in prop_oneof![
                any::<f64>().prop_map(|v| format!("{v:?}")),
                Just("nan".to_string()),
                Just("inf".to_string()),
                Just("-inf".to_string()),
                Just("0.0".to_string()),
                Just("-1.0".to_string()),
                Just("1e308".to_string()),
                Just("\"text\"".to_string()),
                Just("[]".to_string()),
            ],
            cut in proptest::option::of(0usize..4000),
        ) {
            let spans = numbers();
            let (s, e) = spans[which % spans.len()];
            let mut text = format!("{}{}{}", &SLK3661W_TOML[..s], value, &SLK3661W_TOML[e..]);
            if let Some(c) = cut {
                let mut c = c.min(text.len());
                while !text.is_char_boundary(c) {
                    c -= 1;
                }
                text.truncate(c);
            }
            if let Ok(p) = load(&text) {
                let m = ScreenModel::new(&p);
                let _ = steady_state(&m, &OperatingPoint::rated(&m));
            }
        }
    }
}

/// Physics that degenerates is refused with the reason (issue 14): a support without springs,
/// and springs that leave the box free in some direction (no x springs at all: K singular).
#[test]
fn a_support_without_springs_or_a_singular_suspension() {
    let first = SLK3661W_TOML
        .lines()
        .find(|l| l.starts_with("stiffness_n_per_m"))
        .expect("a stiffness line");
    assert_names(
        &edited(first, "stiffness_n_per_m = [0.0, 0.0, 0.0]"),
        "support[0].stiffness_n_per_m",
    );
    let mut no_x = String::new();
    for line in SLK3661W_TOML.lines() {
        if let Some(rest) = line.strip_prefix("stiffness_n_per_m = [") {
            let (_, tail) = rest.split_once(',').expect("three values");
            no_x += &format!("stiffness_n_per_m = [0.0,{tail}\n");
        } else {
            no_x += line;
            no_x.push('\n');
        }
    }
    assert_names(&no_x, "support");
}
