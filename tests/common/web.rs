//! The HTTP side of the tests: raw requests to the HMI and the plant view, a users file made by
//! `springwatch hmi-user`, and a login through the API.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::Duration;

use super::Run;

/// One raw HTTP/1.1 request; the status code, the headers and the body.
pub fn http(port: u16, request: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect to the HMI");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    s.write_all(request.as_bytes()).expect("send");
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    let (head, body) = out.split_once("\r\n\r\n").unwrap_or((&out, ""));
    let code = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, head.to_string(), body.to_string())
}

pub fn post(port: u16, path: &str, headers: &str, body: &str) -> (u16, String, String) {
    http(
        port,
        &format!(
            "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n{headers}\r\n{body}",
            body.len()
        ),
    )
}

/// A users file made by `springwatch hmi-user` (the password on standard input).
pub fn users_file(run: &Run, name: &str, password: &str) -> std::path::PathBuf {
    let mut child = Command::new(super::bin("springwatch"))
        .args(["hmi-user", name])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("springwatch hmi-user");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(format!("{password}\n").as_bytes())
        .expect("password");
    let out = child.wait_with_output().expect("hmi-user");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    assert!(text.contains("$argon2id$"), "{text}");
    assert!(!text.contains(password), "the password itself is not in the file");
    let path = run.path("users.toml");
    std::fs::write(&path, text).expect("users file");
    path
}

/// A login through the API: the `Set-Cookie` line, the cookie itself and the CSRF token.
pub struct Login {
    pub cookie_line: String,
    pub cookie: String,
    pub csrf: String,
}

pub fn login(port: u16, user: &str, password: &str) -> Login {
    let (code, head, body) = post(
        port,
        "/api/login",
        "",
        &format!(r#"{{"user":"{user}","password":"{password}"}}"#),
    );
    assert_eq!(code, 200, "{head}{body}");
    let cookie_line = head
        .lines()
        .find(|l| l.to_ascii_lowercase().starts_with("set-cookie:"))
        .expect("a session cookie")
        .to_string();
    let cookie = cookie_line
        .split_once(':')
        .and_then(|(_, v)| v.trim().split(';').next())
        .expect("cookie")
        .to_string();
    let csrf = serde_json::from_str::<serde_json::Value>(&body).expect("json")["csrf"]
        .as_str()
        .expect("csrf")
        .to_string();
    Login {
        cookie_line,
        cookie,
        csrf,
    }
}

/// A GET whose body is JSON (or, if it is not, the body as a JSON string).
pub fn get_json(port: u16, path: &str) -> (u16, serde_json::Value) {
    let (code, _, body) = http(
        port,
        &format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"),
    );
    (
        code,
        serde_json::from_str(&body).unwrap_or(serde_json::Value::String(body)),
    )
}
