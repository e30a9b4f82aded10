//! `springwatch reproduce --json`: the figures side by side, as data.

use std::process::Command;

#[test]
fn reproduce_json_carries_every_comparison() {
    let out = Command::new(env!("CARGO_BIN_EXE_springwatch"))
        .args(["reproduce", "--json"])
        .output()
        .expect("run springwatch");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let cases = v["cases"].as_array().expect("cases");
    assert_eq!(cases.len(), 2);
    for c in cases {
        for key in [
            "published",
            "consistent_steady",
            "consistent_newmark",
            "printed_eq21_steady",
            "printed_eq21_newmark",
        ] {
            assert_eq!(c[key].as_array().map(|a| a.len()), Some(6), "{key}");
        }
        // The 20 s Newmark run settles to the steady state (to ~1e-7 m, MODEL.md).
        for d in 0..3 {
            let st = c["consistent_steady"][d].as_f64().expect("num");
            let nm = c["consistent_newmark"][d].as_f64().expect("num");
            assert!((st - nm).abs() < 1e-6, "dof {d}: {st} vs {nm}");
        }
        assert!(!c["notes"].as_array().expect("notes").is_empty());
    }
    let y_printed = cases[0]["printed_eq21_steady"][1].as_f64().expect("num");
    assert!((y_printed - 7.840e-3).abs() < 5e-6, "{y_printed}");
    let table = v["sign_table"].as_array().expect("sign table");
    assert_eq!(table.len(), 6);
    assert_eq!(table[0]["model"], "0000 ---+ 0000");
    assert_eq!(table[0]["paper"], "---- -+-+ ++++");
    let sup = &v["supports"]["consistent"];
    assert!((sup[1][1].as_f64().expect("num") - 5.718e-3).abs() < 1e-6);
}
