//! springwatch-hmi: the live view for people, a web page served from the edge PC (ISA-101
//! conventions), with its JSON API, server-sent events and logged-in operator actions.
//!
//! - [`view`]: the pure core: what the page shows, from estimates and alarm transitions.
//! - [`history`]: the trends' history (an hour a second, days a minute) and its file.
//! - [`auth`]: users (argon2), sessions (HttpOnly, SameSite=Strict cookie), CSRF tokens.
//! - [`web`]: the HTTP routes (axum); the page and uPlot are embedded (`assets/`).
//! - [`process`]: the shell: iceoryx2 in, operator actions out, the server.
//! - [`plant`]: plant mode (`springwatch plant-view`): every edge node and screen over the broker.
//! - [`config`]: the `hmi` table of the pipeline settings.

pub mod auth;
pub mod config;
pub mod history;
pub mod plant;
pub mod process;
pub mod view;
pub mod web;
