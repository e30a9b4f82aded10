//! Issue 18's acceptance on this machine: `springwatch run --plant` with 8 simulated screens at
//! real time, one MQTT bridge and the plant view on a real broker. Every screen's break is
//! alarmed on that screen alone, no frame is dropped, every producer keeps real time, and the
//! plant view shows all eight screens, each with its alarm. (Its own test binary: nothing else
//! runs beside it.)

mod common;
mod sparkplug;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Run;
use sparkplug::Mosquitto;

const SCREENS: usize = 8;

/// A child killed when the test ends, however it ends.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn broken(i: usize) -> String {
    format!("k{}y", 1 + i % 4)
}

#[test]
fn eight_screens_at_real_time_are_each_alarmed_right_and_all_shown_in_the_plant_view() {
    let mut run = Run::new("plant-scale");
    let mosquitto = Mosquitto::start(&run.dir, "allow_anonymous true");
    let url = mosquitto.url();
    let mut plant = format!(
        "name = \"scale-pc\"\njournal_dir = \"{}\"\n",
        run.path("journals").display()
    );
    for i in 0..SCREENS {
        let scenario = run.path(&format!("s{i}.toml"));
        std::fs::write(
            &scenario,
            format!(
                "seed = {}\n[[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 40.0\n[[spring_change]]\nspring = \"{}\"\nat_s = 28.0\nfactor = 0.85\n",
                300 + i,
                broken(i)
            ),
        )
        .expect("scenario");
        plant.push_str(&format!(
            "[[screen]]\nname = \"screen-{i}\"\nscenario = \"{}\"\n",
            scenario.display()
        ));
    }
    let plant_file = run.path("plant.toml");
    std::fs::write(&plant_file, plant).expect("plant file");
    let summary = run.path("summary.json");
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--plant",
            plant_file.to_str().expect("path"),
            "--speed",
            "1",
            "--mqtt",
            &url,
            "--summary-json",
            summary.to_str().expect("path"),
        ],
    );
    let view_port = sparkplug::free_port();
    let _view = KillOnDrop(
        Command::new(common::bin("springwatch"))
            .args(["plant-view", "--mqtt", &url, "--hmi", &format!("127.0.0.1:{view_port}")])
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(run.path("plant-view.err")).expect("log"))
            .spawn()
            .expect("springwatch plant-view"),
    );
    // Near the end of the stream (48 s of plant time): every screen in the view, each with its
    // break's alarm.
    let start = Instant::now();
    // Each screen by name, and whether its broken spring's alarm is raised there.
    let worst = |v: &serde_json::Value| -> Vec<(String, bool)> {
        v["nodes"]
            .as_array()
            .into_iter()
            .flatten()
            .flat_map(|n| n["screens"].as_array().cloned().unwrap_or_default())
            .map(|s| {
                let name = s["name"].as_str().unwrap_or("").to_string();
                let i: usize = name
                    .strip_prefix("screen-")
                    .and_then(|n| n.parse().ok())
                    .unwrap_or(usize::MAX);
                let raised = s["alarms"].as_array().is_some_and(|a| {
                    a.iter()
                        .any(|x| x["source"] == broken(i).as_str() && x["active"] == true && x["priority"] != "none")
                });
                (name, raised)
            })
            .collect()
    };
    loop {
        let (code, v) = if std::net::TcpStream::connect(("127.0.0.1", view_port)).is_ok() {
            common::web::get_json(view_port, "/api/plant")
        } else {
            (0, serde_json::Value::Null)
        };
        let w = worst(&v);
        if code == 200 && w.len() == SCREENS && w.iter().all(|(_, raised)| *raised) {
            assert_eq!(v["nodes"].as_array().map(Vec::len), Some(1), "{v}");
            assert_eq!(v["nodes"][0]["node"], "scale-pc");
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(75),
            "the plant view does not show all eight screens with their alarms: {w:?}"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    let status = run.wait(pipeline, Duration::from_secs(90));
    assert!(status.success(), "{}", run.stderr("run"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    let screens = s["screens"].as_array().expect("screens");
    assert_eq!(screens.len(), SCREENS);
    for (i, sc) in screens.iter().enumerate() {
        let alarmed: Vec<&str> = sc["alarms"]
            .as_array()
            .expect("alarms")
            .iter()
            .filter_map(|a| a["source"].as_str())
            .collect();
        assert_eq!(alarmed, [broken(i).as_str()], "screen-{i}: {sc}");
        assert_eq!(sc["frames"]["dropped"], 0, "screen-{i}: {sc}");
        assert_eq!(sc["frames"]["not_received"], 0, "screen-{i}: {sc}");
        assert!(
            sc["real_time_factor"].as_f64().is_some_and(|f| f > 0.99),
            "screen-{i}: {sc}"
        );
    }
    drop(mosquitto);
    run.finish();
}
