//! The alarm acceptance on `evaluate`: zero alarms when healthy (also with load changes),
//! exactly the failed springs at the priority their loss implies, a sensor fault as a sensor
//! alarm and no spring alarm.

use springwatch::evaluate::{AlarmEpisode, EvalOptions, evaluate};
use springwatch_model::ScreenParams;
use springwatch_producer::Scenario;

fn alarms(text: &str) -> Vec<AlarmEpisode> {
    let sc = Scenario::from_toml_str(text, "acceptance").expect("scenario");
    evaluate(&ScreenParams::slk3661w(), &sc, &EvalOptions::default())
        .expect("evaluate")
        .report
        .alarms
}

fn scenario(seed: u64, steady_s: f64, extra: &str) -> String {
    format!(
        "seed = {seed}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = {steady_s}\n{extra}"
    )
}

/// The band a true loss falls in with the default limits (warning 8 %, alarm 20 %, critical 30 %).
fn implied(loss: f64) -> &'static str {
    let limits = springwatch_alarm::AlarmConfig::default();
    if loss >= limits.critical_loss {
        "critical"
    } else if loss >= limits.alarm_loss {
        "alarm"
    } else if loss >= limits.warning_loss {
        "warning"
    } else {
        "none"
    }
}

#[test]
fn no_alarm_when_healthy_also_with_load_changes() {
    assert_eq!(alarms(&scenario(801, 120.0, "")), vec![]);
    let loads = "[[load_change]]\nat_s = 30.0\ndelta_kg = 945.0\n[[load_change]]\nat_s = 60.0\ndelta_kg = 600.0\n[[load_change]]\nat_s = 90.0\ndelta_kg = -1200.0\n";
    assert_eq!(alarms(&scenario(802, 120.0, loads)), vec![]);
    // Less material than the screen file's mass includes: a negative load.
    let lighter = "[[load_change]]\nat_s = 30.0\ndelta_kg = -945.0\n[[load_change]]\nat_s = 70.0\ndelta_kg = 945.0\n";
    assert_eq!(alarms(&scenario(803, 120.0, lighter)), vec![]);
}

#[test]
fn exactly_the_failed_springs_are_alarmed_at_the_priority_their_loss_implies() {
    let cases: [(&[usize], f64); 9] = [
        (&[1], 0.10),
        (&[2], 0.10),
        (&[3], 0.25),
        (&[4], 0.35),
        (&[1, 2], 0.20),
        (&[1, 3], 0.20),
        (&[1, 4], 0.20),
        (&[2, 4], 0.20),
        (&[3], 0.15),
    ];
    for (n, (springs, loss)) in cases.iter().enumerate() {
        let extra: String = springs
            .iter()
            .map(|s| {
                format!(
                    "[[spring_change]]\nspring = \"k{s}y\"\nat_s = 30.0\nfactor = {}\n",
                    1.0 - loss
                )
            })
            .collect();
        let got = alarms(&scenario(810 + n as u64, 40.0, &extra));
        let mut names: Vec<String> = got.iter().map(|a| a.source.clone()).collect();
        names.sort();
        let want: Vec<String> = springs.iter().map(|s| format!("k{s}y")).collect();
        assert_eq!(names, want, "case {n}: {got:?}");
        for a in &got {
            assert_eq!(a.priority, implied(*loss), "case {n}: {a:?}");
            assert!(
                a.raised_at_s > 30.0 && a.raised_at_s < 40.0 && a.cleared_at_s.is_none(),
                "case {n}: {a:?}"
            );
        }
    }
}

#[test]
fn a_sensor_fault_is_a_sensor_alarm_and_no_spring_alarm() {
    for (n, (ch, kind, value)) in [
        ("2y", "gain", "value = 1.03"),
        ("4x", "stuck", ""),
        ("3z", "dropout", ""),
    ]
    .iter()
    .enumerate()
    {
        let extra = format!("[[sensors.fault]]\nchannel = \"{ch}\"\nat_s = 30.0\nkind = \"{kind}\"\n{value}\n");
        let got = alarms(&scenario(830 + n as u64, 40.0, &extra));
        assert_eq!(got.len(), 1, "{ch} {kind}: {got:?}");
        assert_eq!(got[0].source, format!("sensor:{ch}"));
    }
}
