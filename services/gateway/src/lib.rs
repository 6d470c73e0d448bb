//! Gateway: the web dashboard's server (DESIGN §2, §9).
//!
//! * [`users`] — accounts (argon2id hashes) and the audit log in SQLite.
//! * [`auth`] — sessions with CSRF tokens, login rate limiting.
//! * [`hashing`] — the fixed pool of threads that checks passwords.
//! * [`api`] — the REST API (axum) over a [`api::Backend`], with its OpenAPI document, the
//!   live WebSocket and the dashboard's assets.
//! * [`live`] — the live streams' allow-list, request and frames; the report's best frame.
//! * [`pacs`] — clinic integration: each exam's DICOM objects, the cine it records, the PACS
//!   and worklist settings, the printable report's content ([`report_pdf`] lays it out).
//! * [`sender`] — the PACS sender thread: the outbox's writer, C-STORE with retries, audit.
//! * [`service`] — the `aorta gateway` process: all of it over zenoh.
//!
//! The dashboard itself (TypeScript, Vite, uPlot) is in `web/`; `web/build` builds it into
//! `web/dist`, which the gateway serves.

pub mod api;
pub mod auth;
pub mod hashing;
pub mod live;
pub mod pacs;
pub mod report_pdf;
pub mod sender;
pub mod service;
pub mod users;

/// What this crate does today, shown by `aorta up`.
pub const STATUS: &str = "dashboard (live preview, plots, exam panel, e-stop, history), REST API, WebSocket streams, DICOM to the PACS with a durable outbox, worklist, printable PDF report";
