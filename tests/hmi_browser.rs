//! The live view in a real browser: `springwatch run --hmi` on the demo, headless Chromium
//! driven over WebDriver (chromedriver, fantoccini). And the HMI's security from outside: no
//! write without a session and its CSRF token, the cookie's flags, the bind address.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::Run;
use common::web::{Login, get_json, http, login, post, users_file};
use fantoccini::{ClientBuilder, Locator};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port()
}

/// `springwatch run` with the live view on `bind`, its users and journal, and `extra` options.
fn run_with_hmi(run: &mut Run, bind: &str, users: &Path, journal: &Path, extra: &[&str]) -> usize {
    let mut args = vec![
        "run",
        "--hmi",
        bind,
        "--hmi-users",
        users.to_str().expect("path"),
        "--journal",
        journal.to_str().expect("path"),
    ];
    args.extend_from_slice(extra);
    run.spawn("run", "springwatch", &args)
}

struct Driver(std::process::Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn chromedriver(port: u16) -> Driver {
    let child = Command::new("chromedriver")
        .arg(format!("--port={port}"))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver (.ci/run installs chromium-driver)");
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(start.elapsed() < Duration::from_secs(20), "chromedriver did not listen");
        std::thread::sleep(Duration::from_millis(50));
    }
    Driver(child)
}

fn wait_for_port(port: u16, limit: Duration) {
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(start.elapsed() < limit, "nothing listens on {port}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Polls a script until it returns true.
async fn until(c: &fantoccini::Client, what: &str, limit: Duration, script: &str) {
    let start = Instant::now();
    loop {
        let v = c.execute(script, vec![]).await.expect("script");
        if v == serde_json::Value::Bool(true) {
            return;
        }
        let errors = c.execute("return window.__errors || []", vec![]).await.ok();
        assert!(
            start.elapsed() < limit,
            "timed out after {limit:?} waiting for {what}; page errors {errors:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn the_page_shows_the_break_takes_an_acknowledge_and_goes_stale_in_a_real_browser() {
    let mut run = Run::new("hmi-browser");
    let users = users_file(&run, "maria", "springs-2026");
    let (hmi_port, driver_port) = (free_port(), free_port());
    let journal = run.path("alarms.jsonl");
    let pids = run.path("pids.json");
    // Two hours of minutes kept by an earlier HMI, ending an hour ago: the longer range shows
    // them after the restart.
    let now_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_millis() as u64;
    let old_minutes: String = (0..120u64)
        .map(|m| {
            let t = now_ms - 3 * 3_600_000 + 60_000 * m;
            format!(
                "{{\"unix_ms\":{t},\"springs\":[[0.99,0.01],[1.0,0.01],[1.0,0.01],[1.0,0.01]],\"load\":{{\"unix_ms\":{t},\"value\":0.0,\"sigma\":40.0}}}}\n"
            )
        })
        .collect();
    std::fs::write(run.path("alarms.hmi-history.jsonl"), old_minutes).expect("history file");
    let bind = format!("127.0.0.1:{hmi_port}");
    let pipeline = run_with_hmi(
        &mut run,
        &bind,
        &users,
        &journal,
        &["--speed", "2", "--pid-file", pids.to_str().expect("path")],
    );
    wait_for_port(hmi_port, Duration::from_secs(30));

    // Security from outside: no write without a session; none without the CSRF token; the
    // cookie's flags; a wrong password.
    let (code, _, _) = post(hmi_port, "/api/alarms/k1y/ack", "", "{}");
    assert_eq!(code, 401, "a write without a session");
    let (code, _, _) = post(hmi_port, "/api/login", "", r#"{"user":"maria","password":"guess"}"#);
    assert_eq!(code, 401, "a wrong password");
    let Login {
        cookie_line, cookie, ..
    } = login(hmi_port, "maria", "springs-2026");
    assert!(
        cookie_line.contains("HttpOnly") && cookie_line.contains("SameSite=Strict"),
        "{cookie_line}"
    );
    let (code, _, _) = post(hmi_port, "/api/alarms/k1y/ack", &format!("Cookie: {cookie}\r\n"), "{}");
    assert_eq!(code, 403, "a write with the session but without its CSRF token");

    // The API's history of one series.
    let (code, _, body) = http(
        hmi_port,
        "GET /api/history?source=k1y HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 200, "{body}");
    assert!(
        body.contains("\"source\":\"k1y\"") && body.contains("\"points\""),
        "{body}"
    );
    let (code, _, _) = http(
        hmi_port,
        "GET /api/history?source=k9y HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 404);
    // The minutes from the file are served beyond the hour.
    let (code, _, body) = http(
        hmi_port,
        &format!(
            "GET /api/history?source=k1y&since={} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
            now_ms - 4 * 3_600_000
        ),
    );
    assert_eq!(code, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).expect("json");
    let old = v["points"]
        .as_array()
        .expect("points")
        .iter()
        .filter(|p| p[0].as_f64().is_some_and(|t| t < (now_ms - 3_600_000) as f64))
        .count();
    assert_eq!(old, 120, "the two hours of minutes from the history file: {body}");

    let _driver = chromedriver(driver_port);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let shot = run.path("hmi-alarm.png");
    runtime.block_on(async {
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1000"]
            }),
        );
        let c = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&format!("http://127.0.0.1:{driver_port}"))
            .await
            .expect("a Chromium session");
        c.goto(&format!("http://{bind}/")).await.expect("open the page");
        until(&c, "the supports", Duration::from_secs(20), "return !!document.getElementById('spring-k1y')").await;
        // The demo breaks k1y at 35 s of plant time (17.5 s here): its tile turns to alarm.
        until(
            &c,
            "the k1y tile in alarm",
            Duration::from_secs(60),
            "const t = document.getElementById('spring-k1y').closest('.support'); return t.dataset.priority === 'alarm' || t.dataset.priority === 'critical'",
        )
        .await;
        // The four support orbits, x–y and z–y, drawn from the published phasors: closed
        // curves of some extent, with the stroke in mm.
        let orbits = c
            .execute(
                "return [...document.querySelectorAll('svg.orbit polyline')].map(p => { const b = p.getBBox(); return Math.max(b.width, b.height); })",
                vec![],
            )
            .await
            .expect("orbits");
        let extents: Vec<f64> = orbits.as_array().expect("array").iter().filter_map(|v| v.as_f64()).collect();
        assert_eq!(extents.len(), 8, "x–y and z–y for four supports: {extents:?}");
        assert!(extents.iter().all(|&e| e > 0.2 && e <= 2.01), "orbit extents {extents:?}");
        let caption = c
            .execute("return document.getElementById('orbit-1').textContent", vec![])
            .await
            .expect("caption");
        assert!(caption.as_str().is_some_and(|t| t.contains("mm at")), "{caption}");
        // The trend shows the drop: k1y from about 100 % of nominal to about 80 %.
        let trend = c
            .execute("return springData[1].filter(x => x !== null)", vec![])
            .await
            .expect("trend");
        let k1y: Vec<f64> = trend
            .as_array()
            .expect("array")
            .iter()
            .filter_map(|v| v.as_f64())
            .collect();
        let (first, last) = (k1y.iter().copied().fold(f64::MIN, f64::max), *k1y.last().expect("points"));
        assert!(first > 95.0 && last < 85.0, "k1y trend {k1y:?}");
        let png = c.screenshot().await.expect("screenshot");
        std::fs::write(&shot, &png).expect("write the screenshot");
        // The 8 h range brings the minutes from before the hour onto the trend.
        c.find(Locator::Id("range-8h")).await.expect("8 h").click().await.expect("click");
        until(
            &c,
            "the minutes beyond the hour on the trend",
            Duration::from_secs(10),
            "return springData[0].length > 0 && springData[0][0] < Date.now() / 1000 - 2.5 * 3600 && Math.abs(springData[1][0] - 99) < 1e-6",
        )
        .await;
        // Log in, acknowledge: journalled with the operator's name.
        c.find(Locator::Id("user")).await.expect("user").send_keys("maria").await.expect("type");
        c.find(Locator::Id("password")).await.expect("password").send_keys("springs-2026").await.expect("type");
        c.find(Locator::Id("login-button")).await.expect("button").click().await.expect("click");
        until(&c, "the acknowledge button", Duration::from_secs(10), "return !!document.getElementById('ack-k1y')").await;
        c.find(Locator::Id("ack-k1y")).await.expect("ack").click().await.expect("click the button");
        until(
            &c,
            "k1y acknowledged",
            Duration::from_secs(10),
            "const r = document.getElementById('alarm-k1y'); return !!r && r.querySelector('.state').textContent === 'acknowledged'",
        )
        .await;
        // Shelve for 2 h with a reason typed in the row, then unshelve.
        c.find(Locator::Id("shelve-hours-k1y")).await.expect("hours").clear().await.expect("clear");
        c.find(Locator::Id("shelve-hours-k1y")).await.expect("hours").send_keys("2").await.expect("type");
        c.find(Locator::Id("shelve-reason-k1y")).await.expect("reason").send_keys("spring ordered").await.expect("type");
        c.find(Locator::Id("shelve-k1y")).await.expect("shelve").click().await.expect("click");
        until(
            &c,
            "k1y shelved",
            Duration::from_secs(10),
            "const r = document.getElementById('alarm-k1y'); return !!r && r.querySelector('.state').textContent === 'shelved'",
        )
        .await;
        c.find(Locator::Id("unshelve-k1y")).await.expect("unshelve").click().await.expect("click");
        until(
            &c,
            "k1y unshelved",
            Duration::from_secs(10),
            "const r = document.getElementById('alarm-k1y'); return !!r && r.querySelector('.state').textContent !== 'shelved'",
        )
        .await;
        // The producer stops: within 2 s the page shows the data as stale.
        let pid: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&pids).expect("pids")).expect("pid json");
        let producer = pid["producer"].as_i64().expect("producer pid") as libc::pid_t;
        until(&c, "live", Duration::from_secs(5), "return document.body.dataset.stale === 'false'").await;
        // SAFETY: kill(2) on this test's producer.
        unsafe {
            libc::kill(producer, libc::SIGSTOP);
        }
        let stopped = Instant::now();
        until(&c, "stale", Duration::from_secs(5), "return document.body.dataset.stale === 'true'").await;
        let after = stopped.elapsed();
        unsafe {
            libc::kill(producer, libc::SIGCONT);
        }
        assert!(after <= Duration::from_secs(2), "stale {after:?} after the producer stopped");
        let errors = c.execute("return window.__errors", vec![]).await.expect("errors");
        assert_eq!(errors, serde_json::json!([]), "page errors");
        c.close().await.expect("close");
    });
    let status = run.wait(pipeline, Duration::from_secs(120));
    assert!(status.success(), "{}", run.stdout("run"));
    for action in ["ack", "shelve", "unshelve"] {
        assert!(
            common::journalled(&journal, "k1y", action, "maria"),
            "no {action} by maria in the journal"
        );
    }
    // The screenshot of the page in alarm is kept as an artifact.
    let artifact = common::repo().join("target/hmi-alarm.png");
    let _ = std::fs::copy(&shot, &artifact);
    run.finish();
}

#[test]
fn an_address_other_than_loopback_needs_an_explicit_setting() {
    let run = Run::new("hmi-bind");
    let out = run.output(
        "springwatch-hmi",
        &["--bind", "0.0.0.0:0", "--prefix", &run.prefix],
        Duration::from_secs(20),
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("hmi.bind") && err.contains("allow_remote"), "{err}");
    run.finish();
}

/// A page's event stream never ends by itself: SIGTERM (what a dying launcher's children get)
/// still stops the HMI within its grace, with a page connected.
#[test]
fn sigterm_stops_the_hmi_with_a_page_listening() {
    let mut run = Run::new("hmi-term");
    let port = free_port();
    let bind = format!("127.0.0.1:{port}");
    let hmi = run.spawn("hmi", "springwatch-hmi", &["--bind", &bind]);
    wait_for_port(port, Duration::from_secs(20));
    let mut sse = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    sse.write_all(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        .expect("subscribe");
    sse.set_read_timeout(Some(Duration::from_secs(5))).expect("timeout");
    let mut first = [0u8; 64];
    let n = sse.read(&mut first).expect("the stream answers");
    assert!(String::from_utf8_lossy(&first[..n]).starts_with("HTTP/1.1 200"));
    std::thread::sleep(Duration::from_millis(300));
    let stopped = Instant::now();
    run.signal(hmi, libc::SIGTERM);
    let status = run.wait(hmi, Duration::from_secs(10));
    assert!(status.success(), "{}", run.stderr("hmi"));
    assert!(
        stopped.elapsed() < Duration::from_secs(5),
        "stopped after {:?}",
        stopped.elapsed()
    );
    drop(sse);
    run.finish();
}

/// `--stay`: once the stream has ended, the live view and the alarm process stay up, so the
/// result can be looked at and acknowledged; Ctrl-C ends the run cleanly.
#[test]
fn with_stay_the_view_and_the_alarm_process_outlive_the_stream() {
    let mut run = Run::new("hmi-stay");
    let users = users_file(&run, "ana", "screen-deck-7");
    let hmi_port = free_port();
    let journal = run.path("alarms.jsonl");
    let bind = format!("127.0.0.1:{hmi_port}");
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--max-speed",
            "--hmi",
            &bind,
            "--hmi-users",
            users.to_str().expect("path"),
            "--journal",
            journal.to_str().expect("path"),
            "--stay",
        ],
    );
    until_end_of_stream(&run, Duration::from_secs(90));
    assert!(
        run.stdout("run").contains(&format!("http://{bind}/")),
        "{}",
        run.stdout("run")
    );
    std::thread::sleep(Duration::from_secs(2));
    let (code, _, body) = http(
        hmi_port,
        "GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(code, 200, "the view is still served: {body}");
    let state: serde_json::Value = serde_json::from_str(&body).expect("json");
    let k1y = state["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .find(|a| a["source"] == "k1y")
        .expect("k1y")
        .clone();
    assert_eq!(k1y["state"], "unacknowledged", "{k1y}");
    // Acknowledged after the end: the alarm process is still there to take it.
    let Login { cookie, csrf, .. } = login(hmi_port, "ana", "screen-deck-7");
    let (code, _, body) = post(
        hmi_port,
        "/api/alarms/k1y/ack",
        &format!("Cookie: {cookie}\r\nX-CSRF-Token: {csrf}\r\n"),
        "{}",
    );
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("acknowledged"), "{body}");
    run.signal(pipeline, libc::SIGINT);
    let status = run.wait(pipeline, Duration::from_secs(20));
    assert!(status.success(), "{}{}", run.stdout("run"), run.stderr("run"));
    assert!(
        common::journalled(&journal, "k1y", "ack", "ana"),
        "no ack by ana in the journal"
    );
    run.finish();
}

/// A browser session on headless Chromium.
async fn chromium(driver_port: u16) -> fantoccini::Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1000"]
        }),
    );
    ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{driver_port}"))
        .await
        .expect("a Chromium session")
}

/// Waits until `springwatch run` announces that the stream has ended.
fn until_end_of_stream(run: &Run, limit: Duration) {
    let start = Instant::now();
    while !run.stdout("run").contains("The stream has ended") {
        assert!(
            start.elapsed() < limit,
            "no end of stream announced: {}{}",
            run.stdout("run"),
            run.stderr("run")
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Runs `session` in headless Chromium (chromedriver on `driver_port`), then checks that the
/// page raised no script error, and closes it.
fn in_chromium<F, Fut>(driver_port: u16, session: F)
where
    F: FnOnce(fantoccini::Client) -> Fut,
    Fut: std::future::Future<Output = fantoccini::Client>,
{
    let _driver = chromedriver(driver_port);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let c = session(chromium(driver_port).await).await;
        let errors = c.execute("return window.__errors", vec![]).await.expect("errors");
        assert_eq!(errors, serde_json::json!([]), "page errors");
        c.close().await.expect("close");
    });
}

/// Issue 18: one edge PC, three screens of one screen file under their own names (`run
/// --plant`). Each screen's break is alarmed on that screen alone, in its own journal; the
/// HMI's picker lists the three with their worst alarm and opens each; an acknowledge lands in
/// the right screen's journal; the summary has one entry per screen, no frame dropped.
#[test]
fn a_plant_pc_runs_three_screens_each_alarmed_and_acknowledged_on_its_own() {
    let mut run = Run::new("plant-pc");
    let users = users_file(&run, "lena", "deck-three-3");
    let (hmi_port, driver_port) = (free_port(), free_port());
    let journals = run.path("journals");
    let plant = common::plant_file(
        &run,
        "test-pc",
        &journals,
        &[("deck-a", "break-k1y"), ("deck-b", "break-k3y"), ("deck-c", "healthy")],
    );
    let summary = run.path("summary.json");
    let bind = format!("127.0.0.1:{hmi_port}");
    let pipeline = run.spawn(
        "run",
        "springwatch",
        &[
            "run",
            "--plant",
            plant.to_str().expect("path"),
            "--max-speed",
            "--hmi",
            &bind,
            "--hmi-users",
            users.to_str().expect("path"),
            "--summary-json",
            summary.to_str().expect("path"),
            "--stay",
        ],
    );
    until_end_of_stream(&run, Duration::from_secs(120));
    std::thread::sleep(Duration::from_secs(1));

    // The picker's list: every screen, each with its worst alarm.
    let (code, screens) = get_json(hmi_port, "/api/screens");
    assert_eq!(code, 200, "{screens}");
    let worst: Vec<(String, String)> = screens
        .as_array()
        .expect("list")
        .iter()
        .map(|s| {
            (
                s["name"].as_str().unwrap_or("").into(),
                s["worst_priority"].as_str().unwrap_or("").into(),
            )
        })
        .collect();
    let names: Vec<&str> = worst.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["deck-a", "deck-b", "deck-c"], "{screens}");
    assert_ne!(worst[0].1, "none", "deck-a's break: {screens}");
    assert_ne!(worst[1].1, "none", "deck-b's break: {screens}");
    assert_eq!(worst[2].1, "none", "deck-c is healthy: {screens}");
    // Each screen's page state is its own: the broken spring there, and no other.
    let annunciated = |screen: &str| -> Vec<String> {
        let (code, state) = get_json(hmi_port, &format!("/api/state?screen={screen}"));
        assert_eq!(code, 200, "{state}");
        assert_eq!(state["screen"], screen);
        state["alarms"]
            .as_array()
            .expect("alarms")
            .iter()
            .filter(|a| a["kind"] != "notice" && a["active"] == true && a["state"] == "unacknowledged")
            .map(|a| a["source"].as_str().unwrap_or("").to_string())
            .collect()
    };
    assert_eq!(annunciated("deck-a"), ["k1y"]);
    assert_eq!(annunciated("deck-b"), ["k3y"]);
    assert!(annunciated("deck-c").is_empty());
    let (code, body) = get_json(hmi_port, "/api/state?screen=deck-z");
    assert_eq!(code, 404, "{body}");
    assert!(body.to_string().contains("deck-a, deck-b, deck-c"), "{body}");

    // An acknowledge on deck-b reaches deck-b's alarm process and journal only.
    let Login { cookie, csrf, .. } = login(hmi_port, "lena", "deck-three-3");
    let (code, _, body) = post(
        hmi_port,
        "/api/alarms/k3y/ack?screen=deck-b",
        &format!("Cookie: {cookie}\r\nX-CSRF-Token: {csrf}\r\n"),
        "{}",
    );
    assert_eq!(code, 200, "{body}");
    let (code, _, body) = post(
        hmi_port,
        "/api/alarms/k3y/ack?screen=deck-a",
        &format!("Cookie: {cookie}\r\nX-CSRF-Token: {csrf}\r\n"),
        "{}",
    );
    assert_ne!(code, 200, "deck-a has no k3y alarm to acknowledge: {body}");

    // The picker in a real browser: the page opened on deck-b names it and offers all three;
    // choosing deck-a opens deck-a's page.
    in_chromium(driver_port, |c| async move {
        c.goto(&format!("http://{bind}/?screen=deck-b"))
            .await
            .expect("open the page");
        until(
            &c,
            "the picker with three screens",
            Duration::from_secs(20),
            "const p = document.getElementById('screen-picker'); return !p.hidden && p.options.length === 3 && p.value === 'deck-b'",
        )
        .await;
        let header = c
            .find(Locator::Id("screen"))
            .await
            .expect("header")
            .text()
            .await
            .expect("text");
        assert!(header.contains("deck-b"), "{header}");
        let labels = c
            .execute(
                "return [...document.getElementById('screen-picker').options].map(o => o.textContent)",
                vec![],
            )
            .await
            .expect("labels");
        // The streams have ended: every screen is marked stale beside its worst alarm.
        assert_eq!(
            labels,
            serde_json::json!(["deck-a · WARNING · stale", "deck-b · WARNING · stale", "deck-c · stale"]),
        );
        c.execute(
            "const p = document.getElementById('screen-picker'); p.value = 'deck-a'; p.dispatchEvent(new Event('change'));",
            vec![],
        )
        .await
        .expect("choose deck-a");
        until(
            &c,
            "deck-a's page",
            Duration::from_secs(20),
            "return location.search === '?screen=deck-a' && document.getElementById('screen').textContent.includes('deck-a') && !!document.getElementById('spring-k1y') && document.getElementById('spring-k1y').closest('.support').dataset.priority !== 'none'",
        )
        .await;
        c
    });

    run.signal(pipeline, libc::SIGINT);
    let status = run.wait(pipeline, Duration::from_secs(30));
    assert!(status.success(), "{}{}", run.stdout("run"), run.stderr("run"));
    let journal = |s: &str| journals.join(format!("{s}.alarms.jsonl"));
    assert!(common::journalled(&journal("deck-b"), "k3y", "ack", "lena"));
    assert!(!common::journalled(&journal("deck-a"), "k3y", "ack", "lena"));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).expect("summary")).expect("json");
    assert_eq!(summary["plant"], "test-pc");
    let screens = summary["screens"].as_array().expect("screens");
    assert_eq!(screens.len(), 3, "{summary}");
    for (s, broken) in screens.iter().zip([Some("k1y"), Some("k3y"), None]) {
        let f = &s["frames"];
        assert!(f["published"].as_u64().unwrap_or(0) > 1000, "{s}");
        assert_eq!(f["dropped"], 0, "{s}");
        assert_eq!(f["not_received"], 0, "{s}");
        let alarmed: Vec<&str> = s["alarms"]
            .as_array()
            .expect("alarms")
            .iter()
            .filter_map(|a| a["source"].as_str())
            .collect();
        assert_eq!(alarmed, broken.into_iter().collect::<Vec<_>>(), "{s}");
    }
    run.finish();
}

/// Issue 15: with no feed on the deck nothing excites the suspension modes, and the page says
/// so in a real browser: the modes are "too weak to track" and do not check the spring
/// estimates, no frequency is shown as identified, and `notice:modes-untracked` is active.
#[test]
fn without_feed_the_page_says_the_modes_are_too_weak_to_track() {
    let mut run = Run::new("hmi-no-feed");
    let users = users_file(&run, "ines", "no-feed-2026");
    let (hmi_port, driver_port) = (free_port(), free_port());
    let journal = run.path("alarms.jsonl");
    // The paper's screen at light damping, steady for 12 minutes with no impacts and no white
    // forcing: the notice comes once a window's length of windows has found no mode.
    let scenario = run.path("no-feed.toml");
    std::fs::write(
        &scenario,
        format!(
            "name = \"no-feed\"\ndescription = \"Light damping, no feed on the deck.\"\nscreen = {:?}\nseed = 17\n\
             [[phase]]\nkind = \"run-up\"\nduration_s = 8.0\n[[phase]]\nkind = \"steady\"\nduration_s = 720.0\n\
             [ambient]\nforce_rms_n = 0.0\nmoment_rms_n_m = 0.0\n",
            common::config("slk3661w-light.toml")
        ),
    )
    .expect("scenario");
    let bind = format!("127.0.0.1:{hmi_port}");
    let pipeline = run_with_hmi(
        &mut run,
        &bind,
        &users,
        &journal,
        &["--scenario", scenario.to_str().expect("path"), "--max-speed", "--stay"],
    );
    until_end_of_stream(&run, Duration::from_secs(120));
    let (code, state) = get_json(hmi_port, "/api/state");
    assert_eq!(code, 200, "{state}");
    let notice = state["alarms"]
        .as_array()
        .expect("alarms")
        .iter()
        .find(|a| a["source"] == "notice:modes-untracked")
        .cloned()
        .unwrap_or_default();
    assert_eq!(notice["active"], true, "{notice}");
    in_chromium(driver_port, |c| async move {
        c.goto(&format!("http://{bind}/")).await.expect("open the page");
        until(
            &c,
            "the modes too weak to track",
            Duration::from_secs(20),
            "return document.getElementById('modes').textContent.includes('too weak to track them')",
        )
        .await;
        let modes = c
            .execute(
                "return [...document.querySelectorAll('#modes li')].map(li => li.textContent)",
                vec![],
            )
            .await
            .expect("modes");
        let modes: Vec<String> = serde_json::from_value(modes).expect("mode lines");
        // Six modes, none with a frequency, and the line that says why.
        assert_eq!(modes.len(), 7, "{modes:?}");
        assert!(modes[..6].iter().all(|m| m.starts_with("not identified")), "{modes:?}");
        let health = c
            .find(Locator::Id("health"))
            .await
            .expect("health")
            .text()
            .await
            .expect("text");
        assert!(health.contains("modes-untracked"), "{health}");
        c
    });
    run.signal(pipeline, libc::SIGINT);
    let status = run.wait(pipeline, Duration::from_secs(30));
    assert!(status.success(), "{}{}", run.stdout("run"), run.stderr("run"));
    run.finish();
}
