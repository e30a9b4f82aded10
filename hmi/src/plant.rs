//! The HMI in plant mode (`springwatch plant-view`): every edge node and screen of the plant as
//! a Sparkplug host sees them over the broker, with the worst alarm, commissioned state and
//! last data time of each, stale nodes marked with the time they went stale, and an operator's
//! acknowledge sent to the right edge node and screen. Same login, sessions and CSRF rules as
//! the screens' HMI.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use crossbeam::channel::Sender;
use springwatch_mqtt::host::PlantView;
use springwatch_mqtt::plant_view::AckRequest;

use crate::auth::Auth;
use crate::process::HmiError;
use crate::web::{Authed, asset, login, logout, may_read, refused, session, writer};

/// What the plant page's handlers share.
pub struct PlantShared {
    pub view: Arc<Mutex<Option<PlantView>>>,
    pub acks: Sender<AckRequest>,
    pub auth: Auth,
}

impl Authed for PlantShared {
    fn auth(&self) -> &Auth {
        &self.auth
    }
}

const PLANT_HTML: &str = include_str!("../assets/plant.html");

pub fn router(shared: Arc<PlantShared>) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/assets/{file}", get(asset))
        .route("/api/plant", get(plant))
        .route("/api/session", get(session::<PlantShared>))
        .route("/api/login", post(login::<PlantShared>))
        .route("/api/logout", post(logout::<PlantShared>))
        .route("/api/plant/{node}/{screen}/alarms/{source}/ack", post(acknowledge))
        .with_state(shared)
}

async fn page() -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], PLANT_HTML).into_response()
}

async fn plant(State(shared): State<Arc<PlantShared>>, headers: HeaderMap) -> Response {
    if let Err(r) = may_read(shared.as_ref(), &headers) {
        return r;
    }
    match shared.view.lock().map(|v| v.clone()) {
        Ok(Some(v)) => Json(v).into_response(),
        Ok(None) => refused(StatusCode::SERVICE_UNAVAILABLE, "not yet connected to the broker"),
        Err(_) => refused(StatusCode::INTERNAL_SERVER_ERROR, "view unavailable"),
    }
}

async fn acknowledge(
    State(shared): State<Arc<PlantShared>>,
    headers: HeaderMap,
    Path((node, screen, source)): Path<(String, String, String)>,
) -> Response {
    let (_, s) = match writer(shared.as_ref(), &headers) {
        Ok(w) => w,
        Err(r) => return r,
    };
    let (reply, answer) = crossbeam::channel::bounded(1);
    let request = AckRequest {
        node: node.clone(),
        screen: screen.clone(),
        source: source.clone(),
        operator: s.user.clone(),
        reply,
    };
    // Never blocks the page's runtime: a full queue is refused as busy.
    if shared.acks.try_send(request).is_err() {
        return refused(
            StatusCode::SERVICE_UNAVAILABLE,
            "the plant view's broker link is down or busy",
        );
    }
    let answered = tokio::task::spawn_blocking(move || answer.recv_timeout(Duration::from_secs(5))).await;
    match answered {
        Ok(Ok(Ok(()))) => {
            tracing::info!(%node, %screen, %source, operator = %s.user, "acknowledge sent to the edge");
            Json(serde_json::json!({ "node": node, "screen": screen, "source": source, "sent": true })).into_response()
        }
        Ok(Ok(Err(why))) => refused(StatusCode::CONFLICT, &why),
        _ => refused(
            StatusCode::GATEWAY_TIMEOUT,
            "the plant view's broker link did not answer",
        ),
    }
}

#[derive(Debug, Clone)]
pub struct PlantHmiConfig {
    pub bind: SocketAddr,
    pub users: Option<PathBuf>,
    pub read_requires_login: bool,
    pub session_ttl: Duration,
}

/// Serves the plant page until `shutdown` (the host's thread fills `view`).
pub fn serve(
    cfg: &PlantHmiConfig,
    view: Arc<Mutex<Option<PlantView>>>,
    acks: Sender<AckRequest>,
    shutdown: Arc<AtomicBool>,
) -> Result<(), HmiError> {
    let shared = Arc::new(PlantShared {
        view,
        acks,
        auth: Auth::new(cfg.users.as_deref(), cfg.read_requires_login, cfg.session_ttl)?,
    });
    let server = crate::web::Server::bind(cfg.bind)?;
    tracing::info!(addr = %cfg.bind, "plant view serving");
    server.serve_until(router(shared), &shutdown)
}
