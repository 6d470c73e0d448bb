//! A service's presence on the zenoh network.
//!
//! [`Node::start`] opens the session (retrying with exponential backoff while the router is
//! unreachable, until shutdown), declares the liveliness token `alive/<service>` and watches the
//! link: [`LinkState::Disconnected`] is logged and reported when no router (or peer) is reachable,
//! and zenoh reconnects by itself with the configured backoff once the router returns.
//!
//! Everything sent or received goes through [`aorta_proto::encode`] / [`aorta_proto::decode`]:
//! publishers refuse invalid messages, subscribers and queryables drop, count and (rate-limited)
//! log them, so nothing malformed reaches service code.

use std::collections::BTreeSet;
use std::marker::PhantomData;
use std::sync::Arc;
use std::time::Duration;

use aorta_proto::{DecodeError, KeySpace, Topic, ValidationError, WireMessage};
use serde::Serialize;
use serde::de::DeserializeOwned;
use tokio::sync::{mpsc, watch};
use zenoh::qos::{CongestionControl, Priority};

use crate::config::{ConfigError, Mode, ServiceConfig};
use crate::shutdown::Shutdown;
use crate::stats::{self, NodeStats};

/// Runtime failures a service can meet.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// Configuration could not be used.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A zenoh operation failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A message failed validation before sending.
    #[error("refusing to send invalid message: {0}")]
    Invalid(#[from] ValidationError),
    /// Shutdown was asked for before the node came up.
    #[error("shut down before the zenoh session opened")]
    ShutDown,
    /// No session could be opened within `zenoh.open_timeout_s`.
    #[error(
        "no zenoh session to {endpoints} after {waited_s:.1} s ({last}): is the router running, and \
         does it accept another session? (it accepts at most transport.unicast.max_sessions)"
    )]
    Unreachable {
        /// The endpoints tried.
        endpoints: String,
        /// How long it tried, s.
        waited_s: f64,
        /// The last error zenoh gave.
        last: String,
    },
}

fn zerr(e: impl std::fmt::Display) -> RuntimeError {
    RuntimeError::Zenoh(e.to_string())
}

/// Whether the node currently reaches the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkState {
    /// At least one router (clients) or router/peer (peers) is connected; routers are always
    /// connected to themselves.
    Connected,
    /// Nothing reachable; zenoh keeps retrying with backoff.
    Disconnected,
}

/// How a topic's messages are sent.
#[derive(Clone, Copy, Debug)]
struct Qos {
    congestion: CongestionControl,
    priority: Priority,
    express: bool,
}

fn qos_for(topic: Topic) -> Qos {
    match topic {
        Topic::EStop => Qos { congestion: CongestionControl::Block, priority: Priority::RealTime, express: true },
        Topic::TwistCommand | Topic::ImpedanceTarget => {
            Qos { congestion: CongestionControl::Drop, priority: Priority::InteractiveHigh, express: true }
        }
        // Rare commands and records that must arrive (a scanner setting is sent once).
        Topic::ExamReport | Topic::ExamCommand | Topic::ScannerSettings => {
            Qos { congestion: CongestionControl::Block, priority: Priority::DataHigh, express: false }
        }
        // Raw frames and previews are the bulk of the traffic: below everything else, so a
        // congested link drops frames before robot state.
        Topic::UltrasoundFrame | Topic::UltrasoundPreview => {
            Qos { congestion: CongestionControl::Drop, priority: Priority::DataLow, express: false }
        }
        _ => Qos { congestion: CongestionControl::Drop, priority: Priority::Data, express: false },
    }
}

/// A running service's zenoh presence.
pub struct Node {
    service: String,
    session: zenoh::Session,
    keys: KeySpace,
    stats: Arc<NodeStats>,
    link: watch::Receiver<LinkState>,
    shutdown: Shutdown,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Node {
    /// Opens the session described by `config`, retrying while nothing is reachable, declares
    /// `alive/<service>` and starts the link monitor.
    pub async fn start<S>(service: &str, config: &ServiceConfig<S>, shutdown: Shutdown) -> Result<Node, RuntimeError>
    where
        S: Serialize + DeserializeOwned + Default + Clone,
    {
        Self::start_with_base(service, config, None, shutdown).await
    }

    /// Like [`Node::start`], with `base` as the zenoh configuration under the settings when
    /// `zenoh.config_file` is not set (the router's embedded json5).
    pub async fn start_with_base<S>(
        service: &str,
        config: &ServiceConfig<S>,
        base: Option<zenoh::Config>,
        shutdown: Shutdown,
    ) -> Result<Node, RuntimeError>
    where
        S: Serialize + DeserializeOwned + Default + Clone,
    {
        config.check()?;
        let keys = config.keys();
        let token_key = keys.alive(service).map_err(|e| ConfigError::Invalid(e.to_string()))?;
        let zconfig = config.zenoh_config_over(base)?;
        let mut wait = Duration::from_millis(config.zenoh.reconnect_initial_ms);
        let max_wait = Duration::from_millis(config.zenoh.reconnect_max_ms);
        let began = tokio::time::Instant::now();
        let limit = (config.zenoh.open_timeout_s > 0.0).then(|| Duration::from_secs_f64(config.zenoh.open_timeout_s));
        let unreachable = |last: String| RuntimeError::Unreachable {
            endpoints: config.zenoh.connect.join(", "),
            waited_s: began.elapsed().as_secs_f64(),
            last,
        };
        let session = loop {
            // zenoh::open itself can wait long on a router that takes the link but not the session.
            let left = limit.map(|l| l.saturating_sub(began.elapsed()));
            let opened = match left {
                Some(left) => match tokio::time::timeout(left, zenoh::open(zconfig.clone())).await {
                    Ok(r) => r,
                    Err(_) => return Err(unreachable("no answer".into())),
                },
                None => zenoh::open(zconfig.clone()).await,
            };
            match opened {
                Ok(s) => break s,
                Err(e) if limit.is_some_and(|l| began.elapsed() + wait >= l) => return Err(unreachable(e.to_string())),
                Err(e) if config.zenoh.mode == Mode::Client => {
                    tracing::warn!(
                        service,
                        state = "disconnected",
                        endpoints = ?config.zenoh.connect,
                        "router unreachable ({e}); retrying in {} ms",
                        wait.as_millis()
                    );
                    tokio::select! {
                        _ = shutdown.wait() => return Err(RuntimeError::ShutDown),
                        _ = tokio::time::sleep(wait) => {}
                    }
                    wait = (wait * 2).min(max_wait);
                }
                Err(e) => return Err(zerr(e)),
            }
        };
        let token = session.liveliness().declare_token(token_key).await.map_err(zerr)?;
        let (link_tx, link) = watch::channel(LinkState::Connected);
        tokio::spawn(monitor_link(service.to_owned(), session.clone(), config.zenoh.mode, link_tx, shutdown.clone()));
        tracing::info!(service, mode = config.zenoh.mode.as_str(), prefix = keys.prefix(), zid = %session.zid(), "node up");
        Ok(Node { service: service.to_owned(), session, keys, stats: Arc::default(), link, shutdown, _token: token })
    }

    /// The service name (as in `alive/<service>`).
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Key expressions of this node's cell.
    pub fn keys(&self) -> &KeySpace {
        &self.keys
    }

    /// The underlying zenoh session, for what the typed wrappers do not cover (liveliness
    /// queries, benchmarks).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Message counters.
    pub fn stats(&self) -> &Arc<NodeStats> {
        &self.stats
    }

    /// A receiver that sees every link state change.
    pub fn link_watch(&self) -> watch::Receiver<LinkState> {
        self.link.clone()
    }

    /// The process's shutdown signal.
    pub fn shutdown(&self) -> &Shutdown {
        &self.shutdown
    }

    /// Declares a typed publisher on `topic`.
    pub async fn publisher<M: WireMessage>(&self, topic: Topic) -> Result<TypedPublisher<M>, RuntimeError> {
        let key = self.keys.topic(topic);
        let q = qos_for(topic);
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(q.congestion)
            .priority(q.priority)
            .express(q.express)
            .await
            .map_err(zerr)?;
        let counters = self.stats.topic(&key);
        Ok(TypedPublisher { publisher, counters, key, _m: PhantomData })
    }

    /// Subscribes to `topic`; `handler` receives only messages that decoded and validated.
    pub async fn subscribe<M, F>(&self, topic: Topic, handler: F) -> Result<Subscription, RuntimeError>
    where
        M: WireMessage,
        F: Fn(M) + Send + Sync + 'static,
    {
        self.subscribe_key(self.keys.topic(topic), handler).await
    }

    /// Like [`Node::subscribe`] for an explicit key.
    async fn subscribe_key<M, F>(&self, key: String, handler: F) -> Result<Subscription, RuntimeError>
    where
        M: WireMessage,
        F: Fn(M) + Send + Sync + 'static,
    {
        let counters = self.stats.topic(&key);
        let k = key.clone();
        let sub = self
            .session
            .declare_subscriber(key)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                match aorta_proto::decode::<M>(&bytes) {
                    Ok(m) => {
                        counters.accepted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        handler(m);
                    }
                    Err(e) => stats::reject(&counters, &k, &e),
                }
            })
            .await
            .map_err(zerr)?;
        Ok(Subscription { _sub: sub })
    }

    /// Subscribes to `topic` keeping only the latest valid message (state-like topics).
    pub async fn subscribe_latest<M: WireMessage + Clone>(
        &self,
        topic: Topic,
    ) -> Result<(Subscription, watch::Receiver<Option<M>>), RuntimeError> {
        let (tx, rx) = watch::channel(None);
        let sub = self
            .subscribe(topic, move |m: M| {
                tx.send_replace(Some(m));
            })
            .await?;
        Ok((sub, rx))
    }

    /// Follows the liveliness tokens of the cell: the receiver holds the names of the services
    /// whose `alive/<service>` token is seen now (history included) and changes when one comes
    /// or goes — a crashed service's token goes at once, a frozen one's only with its session's
    /// lease.
    pub async fn watch_alive(&self) -> Result<(AliveWatch, watch::Receiver<BTreeSet<String>>), RuntimeError> {
        let (tx, rx) = watch::channel(BTreeSet::new());
        let sub = self
            .session
            .liveliness()
            .declare_subscriber(self.keys.alive_all())
            .history(true)
            .callback(move |sample| {
                if let Some((_, _, service)) = KeySpace::parse_alive(sample.key_expr().as_str()) {
                    let up = sample.kind() == zenoh::sample::SampleKind::Put;
                    tx.send_if_modified(|a| if up { a.insert(service.to_owned()) } else { a.remove(service) });
                }
            })
            .await
            .map_err(zerr)?;
        Ok((AliveWatch { _sub: sub }, rx))
    }

    /// Subscribes to `topic` into a bounded queue; messages arriving while it is full are dropped
    /// and counted as `overflowed`.
    pub async fn subscribe_queue<M: WireMessage>(
        &self,
        topic: Topic,
        capacity: usize,
    ) -> Result<(Subscription, mpsc::Receiver<M>), RuntimeError> {
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let counters = self.stats.topic(&self.keys.topic(topic));
        let sub = self
            .subscribe(topic, move |m: M| {
                if tx.try_send(m).is_err() {
                    counters.overflowed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await?;
        Ok((sub, rx))
    }

    /// Declares a typed queryable on `topic`. Valid requests arrive on the returned queue as
    /// [`PendingQuery`]s; invalid ones are answered with an error reply naming the problem and
    /// counted, and never reach the service.
    pub async fn queryable<Req: WireMessage, Rep: WireMessage>(
        &self,
        topic: Topic,
        capacity: usize,
    ) -> Result<mpsc::Receiver<PendingQuery<Req, Rep>>, RuntimeError> {
        let key = self.keys.topic(topic);
        let queryable = self.session.declare_queryable(key.clone()).await.map_err(zerr)?;
        let (tx, rx) = mpsc::channel(capacity.max(1));
        let counters = self.stats.topic(&key);
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            loop {
                let query = tokio::select! {
                    _ = shutdown.wait() => break,
                    q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
                };
                let decoded = match query.payload() {
                    Some(p) => aorta_proto::decode::<Req>(&p.to_bytes()),
                    None => Err(DecodeError::Invalid {
                        type_name: aorta_proto::message_name::<Req>(),
                        source: ValidationError::Missing { field: "payload".into() },
                    }),
                };
                match decoded {
                    Ok(request) => {
                        counters.accepted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let pending = PendingQuery { request, query, _rep: PhantomData };
                        if let Err(mpsc::error::TrySendError::Full(p)) = tx.try_send(pending) {
                            counters.overflowed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let _ = p.query.reply_err("busy: too many pending requests").await;
                        }
                    }
                    Err(e) => {
                        stats::reject(&counters, &key, &e);
                        let _ = query.reply_err(e.to_string()).await;
                    }
                }
            }
        });
        Ok(rx)
    }

    /// Sends `request` to the queryable on `topic` and returns its first reply.
    pub async fn query<Req: WireMessage, Rep: WireMessage>(
        &self,
        topic: Topic,
        request: &Req,
        timeout: Duration,
    ) -> Result<Rep, QueryError> {
        let payload = aorta_proto::encode(request).map_err(QueryError::Invalid)?;
        let replies = self
            .session
            .get(self.keys.topic(topic))
            .payload(payload)
            .timeout(timeout)
            .await
            .map_err(|e| QueryError::Transport(e.to_string()))?;
        match replies.recv_async().await {
            Ok(reply) => match reply.result() {
                Ok(sample) => aorta_proto::decode::<Rep>(&sample.payload().to_bytes()).map_err(QueryError::BadReply),
                Err(err) => Err(QueryError::Refused(String::from_utf8_lossy(&err.payload().to_bytes()).into_owned())),
            },
            Err(_) => Err(QueryError::NoReply(topic)),
        }
    }

    /// Names of the services whose liveliness token is currently visible in this cell.
    pub async fn alive_services(&self, timeout: Duration) -> Result<Vec<String>, RuntimeError> {
        alive_services(&self.session, &self.keys.alive_all(), timeout).await
    }

    /// Closes the session (the liveliness token vanishes for everyone).
    pub async fn close(self) {
        let service = self.service.clone();
        if let Err(e) = self.session.close().await {
            tracing::warn!(service, "closing zenoh session: {e}");
        }
        tracing::info!(service, "node down");
    }
}

/// `(site, cell, service)` of every liveliness token matching `selector`, sorted.
pub async fn alive_tokens(
    session: &zenoh::Session,
    selector: &str,
    timeout: Duration,
) -> Result<Vec<(String, String, String)>, RuntimeError> {
    let replies = session.liveliness().get(selector).timeout(timeout).await.map_err(zerr)?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some((site, cell, service)) = KeySpace::parse_alive(sample.key_expr().as_str())
        {
            out.push((site.to_owned(), cell.to_owned(), service.to_owned()));
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

async fn alive_services(
    session: &zenoh::Session,
    selector: &str,
    timeout: Duration,
) -> Result<Vec<String>, RuntimeError> {
    Ok(alive_tokens(session, selector, timeout).await?.into_iter().map(|(_, _, s)| s).collect())
}

async fn monitor_link(
    service: String,
    session: zenoh::Session,
    mode: Mode,
    tx: watch::Sender<LinkState>,
    shutdown: Shutdown,
) {
    let mut ticker = tokio::time::interval(Duration::from_millis(200));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = shutdown.wait() => return,
            _ = ticker.tick() => {}
        }
        if session.is_closed() {
            return;
        }
        let routers = session.info().routers_zid().await.count();
        let peers = session.info().peers_zid().await.count();
        let state = match mode {
            Mode::Router => LinkState::Connected,
            Mode::Client => {
                if routers > 0 {
                    LinkState::Connected
                } else {
                    LinkState::Disconnected
                }
            }
            Mode::Peer => {
                if routers + peers > 0 {
                    LinkState::Connected
                } else {
                    LinkState::Disconnected
                }
            }
        };
        let previous = tx.send_replace(state);
        if previous != state {
            match state {
                LinkState::Disconnected => {
                    tracing::warn!(service, state = "disconnected", "lost the zenoh network; reconnecting with backoff")
                }
                LinkState::Connected => {
                    tracing::info!(service, state = "connected", routers, peers, "zenoh network reachable again")
                }
            }
        }
    }
}

/// Keeps a liveliness subscription alive ([`Node::watch_alive`]); dropping it undeclares it.
pub struct AliveWatch {
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// Keeps a subscription alive; dropping it undeclares the subscriber.
pub struct Subscription {
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// A typed publisher: validates, encodes, counts.
pub struct TypedPublisher<M> {
    publisher: zenoh::pubsub::Publisher<'static>,
    counters: Arc<stats::TopicCounters>,
    key: String,
    _m: PhantomData<fn(M)>,
}

impl<M: WireMessage> TypedPublisher<M> {
    /// Publishes `msg` after validating it.
    pub async fn put(&self, msg: &M) -> Result<(), RuntimeError> {
        let bytes = aorta_proto::encode(msg)?;
        self.publisher.put(bytes).await.map_err(zerr)?;
        self.counters.published.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Ok(())
    }

    /// The key expression published on.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// Until `shutdown`, every `period` (missed ticks skipped): publishes what `make` returns
    /// (`None`: nothing this tick). Failures are counted and logged, never fatal.
    pub async fn put_every(
        &self,
        period: std::time::Duration,
        shutdown: &Shutdown,
        mut make: impl FnMut() -> Option<M>,
    ) {
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut failures = 0u64;
        loop {
            tokio::select! {
                _ = shutdown.wait() => break,
                _ = tick.tick() => {
                    let Some(msg) = make() else { continue };
                    if let Err(e) = self.put(&msg).await {
                        failures += 1;
                        tracing::warn!(key = %self.key, failures, "publish failed: {e}");
                    }
                }
            }
        }
    }
}

/// A validated request waiting for the service's answer.
pub struct PendingQuery<Req, Rep> {
    /// The decoded, validated request.
    pub request: Req,
    query: zenoh::query::Query,
    _rep: PhantomData<fn(Rep)>,
}

impl<Req, Rep: WireMessage> PendingQuery<Req, Rep> {
    /// Answers with `reply` (validated first; an invalid reply becomes an error reply).
    pub async fn reply(self, reply: &Rep) -> Result<(), RuntimeError> {
        match aorta_proto::encode(reply) {
            Ok(bytes) => self.query.reply(self.query.key_expr().clone(), bytes).await.map_err(zerr),
            Err(e) => {
                let _ = self.query.reply_err(format!("internal error: invalid reply: {e}")).await;
                Err(RuntimeError::Invalid(e))
            }
        }
    }

    /// Answers with an error reply carrying `message`.
    pub async fn refuse(self, message: &str) -> Result<(), RuntimeError> {
        self.query.reply_err(message.to_owned()).await.map_err(zerr)
    }
}

/// Why a query got no usable answer.
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    /// The request failed validation and was not sent.
    #[error("request not sent: {0}")]
    Invalid(ValidationError),
    /// Zenoh could not send it.
    #[error("query failed: {0}")]
    Transport(String),
    /// The queryable answered with an error.
    #[error("refused: {0}")]
    Refused(String),
    /// The reply did not decode or validate.
    #[error("bad reply: {0}")]
    BadReply(DecodeError),
    /// Nobody answered before the timeout.
    #[error("no reply on {0} (is the service running?)")]
    NoReply(Topic),
}
