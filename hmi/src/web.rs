//! The HTTP side (axum): the page and its assets, embedded; the JSON API; server-sent events;
//! login, logout and the operator actions, each write checked for a session and its CSRF token.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use tokio::sync::{broadcast, oneshot};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::BroadcastStream;

use crate::auth::{self, Sessions};
use crate::view::HmiState;

/// What a page's write asks of the alarm process.
#[derive(Debug)]
pub struct ActionRequest {
    /// Which of the HMI's screens (its index).
    pub screen: usize,
    pub action: springwatch_wire::OperatorAction,
    pub source: String,
    pub operator: String,
    pub duration_s: f64,
    pub reason: String,
    /// The alarm process's answer: the state afterwards, or why not.
    pub reply: oneshot::Sender<Result<String, String>>,
}

/// One screen's state and the updates of its pages.
pub struct ScreenSlot {
    pub name: String,
    pub hmi: Mutex<HmiState>,
    pub updates: broadcast::Sender<String>,
}

/// Everything the handlers share.
pub struct Shared {
    /// The screens, in the picker's order.
    pub screens: Vec<ScreenSlot>,
    pub auth: auth::Auth,
    pub actions: crossbeam::channel::Sender<ActionRequest>,
}

/// What the login, logout and session routes need: the screens' HMI and the plant view both
/// have it (one users file, one kind of session).
pub trait Authed: Send + Sync + 'static {
    fn auth(&self) -> &auth::Auth;
}

impl Authed for Shared {
    fn auth(&self) -> &auth::Auth {
        &self.auth
    }
}

/// How long open connections get to close at a stop.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(1);

/// The listening socket and the small runtime that serves it (the screens' HMI and the plant
/// page alike): bound first, so that a taken address is refused before anything else starts.
pub struct Server {
    runtime: tokio::runtime::Runtime,
    listener: tokio::net::TcpListener,
}

impl Server {
    pub fn bind(addr: std::net::SocketAddr) -> Result<Server, crate::process::HmiError> {
        use crate::process::HmiError;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(HmiError::Server)?;
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind(addr))
            .map_err(|source| HmiError::Bind { addr, source })?;
        Ok(Server { runtime, listener })
    }

    /// Serves until `shutdown` is set. A graceful stop waits for every connection to close,
    /// and a page's event stream never does: after the grace the server goes anyway (a stop
    /// must not hang on a browser).
    pub fn serve_until(self, app: Router, shutdown: &Arc<AtomicBool>) -> Result<(), crate::process::HmiError> {
        let stopped = || {
            let shutdown = Arc::clone(shutdown);
            async move {
                while !shutdown.load(Ordering::Relaxed) {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        };
        let Server { runtime, listener } = self;
        runtime
            .block_on(async {
                let server = axum::serve(listener, app).with_graceful_shutdown(stopped());
                tokio::select! {
                    r = server => r,
                    _ = async {
                        stopped().await;
                        tokio::time::sleep(SHUTDOWN_GRACE).await;
                    } => {
                        tracing::info!("open pages cut off at the stop");
                        Ok(())
                    }
                }
            })
            .map_err(crate::process::HmiError::Server)
    }
}

const INDEX_HTML: &str = include_str!("../assets/index.html");
const APP_JS: &str = include_str!("../assets/app.js");
const STYLE_CSS: &str = include_str!("../assets/style.css");
const UPLOT_JS: &str = include_str!("../assets/uPlot.iife.min.js");
const UPLOT_CSS: &str = include_str!("../assets/uPlot.min.css");
const UPLOT_LICENSE: &str = include_str!("../assets/LICENSE-uPlot");

pub fn router(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/", get(index))
        .route("/assets/{file}", get(asset))
        .route("/api/screens", get(screens))
        .route("/api/state", get(state))
        .route("/api/events", get(events))
        .route("/api/history", get(history))
        .route("/api/session", get(session::<Shared>))
        .route("/api/login", post(login::<Shared>))
        .route("/api/logout", post(logout::<Shared>))
        .route("/api/alarms/{source}/{action}", post(alarm_action))
        .with_state(shared)
}

fn now_ms() -> u64 {
    springwatch_alarm::process::unix_ms()
}

pub(crate) fn refused(status: StatusCode, why: &str) -> Response {
    (status, Json(serde_json::json!({ "error": why }))).into_response()
}

/// The session of this request, if it has a live one.
fn session_of(shared: &impl Authed, headers: &HeaderMap) -> Option<(String, auth::Session)> {
    let cookie = headers.get(header::COOKIE)?.to_str().ok()?;
    let token = auth::token_in(cookie)?;
    let sessions = shared.auth().sessions.lock().ok()?;
    sessions.get(token).map(|s| (token.to_string(), s.clone()))
}

/// Reading is open unless the settings say otherwise.
pub(crate) fn may_read(shared: &impl Authed, headers: &HeaderMap) -> Result<(), Response> {
    if shared.auth().read_requires_login && session_of(shared, headers).is_none() {
        return Err(refused(StatusCode::UNAUTHORIZED, "log in to read"));
    }
    Ok(())
}

/// A write needs a session and its CSRF token in the header.
pub(crate) fn writer(shared: &impl Authed, headers: &HeaderMap) -> Result<(String, auth::Session), Response> {
    let Some((token, s)) = session_of(shared, headers) else {
        return Err(refused(StatusCode::UNAUTHORIZED, "not logged in"));
    };
    let csrf = headers
        .get(auth::CSRF_HEADER)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    if !auth::same(csrf, &s.csrf) {
        return Err(refused(StatusCode::FORBIDDEN, "missing or wrong CSRF token"));
    }
    Ok((token, s))
}

async fn index() -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML).into_response()
}

pub(crate) async fn asset(Path(file): Path<String>) -> Response {
    let (body, kind) = match file.as_str() {
        "app.js" => (APP_JS, "text/javascript; charset=utf-8"),
        "style.css" => (STYLE_CSS, "text/css; charset=utf-8"),
        "uPlot.iife.min.js" => (UPLOT_JS, "text/javascript; charset=utf-8"),
        "uPlot.min.css" => (UPLOT_CSS, "text/css; charset=utf-8"),
        "LICENSE-uPlot" => (UPLOT_LICENSE, "text/plain; charset=utf-8"),
        _ => return refused(StatusCode::NOT_FOUND, "no such asset"),
    };
    ([(header::CONTENT_TYPE, kind)], body).into_response()
}

/// `?screen=NAME`: which screen a request is about (none: the first).
#[derive(Debug, Deserialize)]
struct ScreenQuery {
    screen: Option<String>,
}

/// The screen a request names, or the refusal that names the screens there are.
fn screen_of<'a>(shared: &'a Shared, name: Option<&str>) -> Result<(usize, &'a ScreenSlot), Response> {
    let found = match name {
        None => shared.screens.first().map(|s| (0, s)),
        Some(n) => shared.screens.iter().enumerate().find(|(_, s)| s.name == n),
    };
    found.ok_or_else(|| {
        let names: Vec<&str> = shared.screens.iter().map(|s| s.name.as_str()).collect();
        refused(
            StatusCode::NOT_FOUND,
            &format!(
                "no screen {:?} on this HMI; it shows {}",
                name.unwrap_or(""),
                names.join(", ")
            ),
        )
    })
}

/// The screens, each with its worst annunciated alarm and whether its data are stale: the
/// picker's list.
async fn screens(State(shared): State<Arc<Shared>>, headers: HeaderMap) -> Response {
    if let Err(r) = may_read(shared.as_ref(), &headers) {
        return r;
    }
    let now = now_ms();
    let list: Vec<serde_json::Value> = shared
        .screens
        .iter()
        .map(|s| {
            let (worst, stale) = s
                .hmi
                .lock()
                .map(|h| (h.worst_priority(), h.is_stale(now)))
                .unwrap_or(("none", true));
            serde_json::json!({ "name": s.name, "worst_priority": worst, "stale": stale })
        })
        .collect();
    Json(list).into_response()
}

async fn state(State(shared): State<Arc<Shared>>, headers: HeaderMap, Query(q): Query<ScreenQuery>) -> Response {
    if let Err(r) = may_read(shared.as_ref(), &headers) {
        return r;
    }
    let slot = match screen_of(&shared, q.screen.as_deref()) {
        Ok((_, s)) => s,
        Err(r) => return r,
    };
    let Ok(mut hmi) = slot.hmi.lock() else {
        return refused(StatusCode::INTERNAL_SERVER_ERROR, "state unavailable");
    };
    Json(hmi.view(now_ms(), false)).into_response()
}

async fn events(State(shared): State<Arc<Shared>>, headers: HeaderMap, Query(q): Query<ScreenQuery>) -> Response {
    if let Err(r) = may_read(shared.as_ref(), &headers) {
        return r;
    }
    let slot = match screen_of(&shared, q.screen.as_deref()) {
        Ok((_, s)) => s,
        Err(r) => return r,
    };
    let stream = BroadcastStream::new(slot.updates.subscribe()).filter_map(|m| {
        // A client too slow for the updates misses some (lagged): the next one is whole.
        m.ok()
            .map(|json| Ok::<Event, std::convert::Infallible>(Event::default().event("state").data(json)))
    });
    Sse::new(stream)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(5)))
        .into_response()
}

#[derive(Debug, Deserialize)]
struct HistoryQuery {
    screen: Option<String>,
    /// One series: `k1y` … `k4y` (fraction of nominal) or `load` (kg); none: all of them.
    source: Option<String>,
    /// From this time, Unix ms (default: the whole hour kept).
    since: Option<u64>,
}

async fn history(State(shared): State<Arc<Shared>>, headers: HeaderMap, Query(q): Query<HistoryQuery>) -> Response {
    if let Err(r) = may_read(shared.as_ref(), &headers) {
        return r;
    }
    let slot = match screen_of(&shared, q.screen.as_deref()) {
        Ok((_, s)) => s,
        Err(r) => return r,
    };
    let Ok(hmi) = slot.hmi.lock() else {
        return refused(StatusCode::INTERNAL_SERVER_ERROR, "state unavailable");
    };
    let history = hmi.history(q.since.unwrap_or(0));
    match q.source.as_deref() {
        None => Json(history).into_response(),
        Some(source) => match history.series(source) {
            Some(points) => Json(serde_json::json!({ "source": source, "points": points })).into_response(),
            None => refused(StatusCode::NOT_FOUND, "history is kept for k1y, k2y, k3y, k4y and load"),
        },
    }
}

pub(crate) async fn session<S: Authed>(State(shared): State<Arc<S>>, headers: HeaderMap) -> Response {
    let s = session_of(shared.as_ref(), &headers);
    Json(serde_json::json!({
        "user": s.as_ref().map(|(_, s)| s.user.clone()),
        "csrf": s.as_ref().map(|(_, s)| s.csrf.clone()),
    }))
    .into_response()
}

#[derive(Debug, Deserialize)]
pub(crate) struct Login {
    user: String,
    password: String,
}

pub(crate) async fn login<S: Authed>(State(shared): State<Arc<S>>, Json(l): Json<Login>) -> Response {
    let users = shared.auth().users.clone();
    let (user, password) = (l.user.clone(), l.password);
    // argon2 is deliberately slow: off the async workers.
    let ok = tokio::task::spawn_blocking(move || users.verify(&user, &password))
        .await
        .unwrap_or(false);
    if !ok {
        tracing::warn!(user = %l.user, "login refused");
        return refused(StatusCode::UNAUTHORIZED, "wrong user name or password");
    }
    let Ok(mut sessions) = shared.auth().sessions.lock() else {
        return refused(StatusCode::INTERNAL_SERVER_ERROR, "sessions unavailable");
    };
    let Some((token, s)) = sessions.open(&l.user) else {
        return refused(StatusCode::INTERNAL_SERVER_ERROR, "no random source for a session");
    };
    tracing::info!(user = %l.user, "logged in");
    let mut r = Json(serde_json::json!({ "user": s.user, "csrf": s.csrf })).into_response();
    if let Ok(v) = HeaderValue::from_str(&sessions.cookie(&token)) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

pub(crate) async fn logout<S: Authed>(State(shared): State<Arc<S>>, headers: HeaderMap) -> Response {
    let (token, _) = match writer(shared.as_ref(), &headers) {
        Ok(w) => w,
        Err(r) => return r,
    };
    if let Ok(mut sessions) = shared.auth().sessions.lock() {
        sessions.close(&token);
    }
    let mut r = Json(serde_json::json!({ "user": null })).into_response();
    if let Ok(v) = HeaderValue::from_str(&Sessions::expired_cookie()) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
    r
}

#[derive(Debug, Default, Deserialize)]
struct ActionBody {
    #[serde(default)]
    duration_s: f64,
    #[serde(default)]
    reason: String,
}

async fn alarm_action(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
    Path((source, action)): Path<(String, String)>,
    Query(q): Query<ScreenQuery>,
    body: Option<Json<ActionBody>>,
) -> Response {
    use springwatch_wire::OperatorAction;
    let (_, s) = match writer(shared.as_ref(), &headers) {
        Ok(w) => w,
        Err(r) => return r,
    };
    let (screen, slot) = match screen_of(&shared, q.screen.as_deref()) {
        Ok(found) => found,
        Err(r) => return r,
    };
    let screen_name = slot.name.clone();
    let action = match action.as_str() {
        "ack" => OperatorAction::Ack,
        "shelve" => OperatorAction::Shelve,
        "unshelve" => OperatorAction::Unshelve,
        _ => return refused(StatusCode::NOT_FOUND, "actions are ack, shelve and unshelve"),
    };
    let body = body.map(|Json(b)| b).unwrap_or_default();
    let max = springwatch_wire::alarm::MAX_COMMAND_DURATION_S;
    if action == OperatorAction::Shelve && !(body.duration_s > 0.0 && body.duration_s <= max) {
        return refused(
            StatusCode::BAD_REQUEST,
            "shelve needs duration_s, more than 0 and at most a year",
        );
    }
    let (reply, answer) = oneshot::channel();
    let request = ActionRequest {
        screen,
        action,
        source: source.clone(),
        operator: s.user.clone(),
        duration_s: body.duration_s,
        reason: body.reason,
        reply,
    };
    // Never blocks the page's runtime: a full queue is refused as busy.
    if shared.actions.try_send(request).is_err() {
        return refused(
            StatusCode::SERVICE_UNAVAILABLE,
            "the HMI's link to the alarm process is down or busy",
        );
    }
    match tokio::time::timeout(Duration::from_secs(5), answer).await {
        Ok(Ok(Ok(state))) => {
            tracing::info!(screen = %screen_name, %source, %action, operator = %s.user, %state, "operator action done");
            Json(serde_json::json!({ "screen": screen_name, "source": source, "state": state })).into_response()
        }
        Ok(Ok(Err(why))) => refused(StatusCode::CONFLICT, &why),
        _ => refused(StatusCode::GATEWAY_TIMEOUT, "the alarm process did not answer"),
    }
}
