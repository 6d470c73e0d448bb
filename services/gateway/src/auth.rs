//! Sessions and login rate limiting. Pure: time comes in as an argument (s); tokens come from
//! the OS's random source.
//!
//! * A session is a random 256-bit token (the `aorta_session` cookie: HttpOnly, SameSite=Strict)
//!   with its own random CSRF token, which every state-changing request must echo in the
//!   `X-CSRF-Token` header (a cross-site form cannot read it). Sessions end after
//!   `idle_timeout_s` without a request ([`Sessions::touch`]; an open live stream only checks
//!   liveness, [`Sessions::live`], so it does not keep a session alive) and after
//!   `absolute_timeout_s` in any case. A session remembers the user's generation: the API
//!   re-reads the user at every request and ends it when the user was deleted or the password
//!   changed.
//! * Login rate limiting ([`LoginLimiter`]) is built so that a stranger cannot lock real users
//!   out (behind a proxy every user has the same address):
//!   1. failures for a known user name are counted per name; after `max_failures` within
//!      `window_s` the next attempt for that name waits `min(2^k s, max_backoff_s)` after the
//!      last failure (k = failures beyond `max_failures`, so 1 s, 2 s, 4 s, …) — a backoff, not
//!      a lockout: the right password gets in after at most `max_backoff_s`;
//!   2. failures for unknown names (spraying, enumeration) are counted per client address,
//!      which is refused for the rest of `window_s` after `max_failures` of them; this never
//!      refuses a known name;
//!   3. a successful login clears the name's and its address's failures;
//!   4. an attempt is counted as a failure when it starts ([`LoginLimiter::begin`], before the
//!      slow password check) and uncounted on success or when it could not be decided, so
//!      parallel attempts cannot all pass the check: at most `max_failures` get to it.
//!
//!   Refusals read the same for known and unknown names. One thing still shows: an address
//!   refused for unknown names still gets its attempts for known names checked (401, not 429),
//!   so it can tell that those names exist — the price of (2).
//! * At most `max_concurrent_hashes` password checks run at once (on as many threads, see
//!   [`crate::hashing`]), and at most `max_waiting_logins` logins wait for one; further logins
//!   are answered 503.

use std::collections::{HashMap, VecDeque};

use argon2::password_hash::rand_core::{OsRng, RngCore};

use crate::users::Role;

/// Session and rate-limit settings (config `[service.auth]`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AuthSettings {
    /// A session without a request this long ends, s.
    pub idle_timeout_s: f64,
    /// A session ends this long after login whatever happens, s.
    pub absolute_timeout_s: f64,
    /// Failed logins per known user name (then a backoff) or per client address for unknown
    /// names (then refused) allowed in `window_s`.
    pub max_failures: usize,
    /// The rate-limit window, s.
    pub window_s: f64,
    /// Longest wait between attempts for a known user name past `max_failures`, s.
    pub max_backoff_s: f64,
    /// Password checks (argon2, CPU- and memory-heavy) running at once.
    pub max_concurrent_hashes: usize,
    /// Logins waiting for a password check before further ones are answered 503.
    pub max_waiting_logins: usize,
}

impl Default for AuthSettings {
    fn default() -> Self {
        Self {
            idle_timeout_s: 1800.0,
            absolute_timeout_s: 12.0 * 3600.0,
            max_failures: 5,
            window_s: 300.0,
            max_backoff_s: 30.0,
            max_concurrent_hashes: 2,
            max_waiting_logins: 32,
        }
    }
}

impl AuthSettings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, lo, hi) in [
            ("auth.idle_timeout_s", self.idle_timeout_s, 10.0, 86_400.0),
            ("auth.absolute_timeout_s", self.absolute_timeout_s, 60.0, 7.0 * 86_400.0),
            ("auth.window_s", self.window_s, 1.0, 86_400.0),
            ("auth.max_backoff_s", self.max_backoff_s, 1.0, 3600.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        for (key, v, lo, hi) in [
            ("auth.max_failures", self.max_failures, 1, 1000),
            ("auth.max_concurrent_hashes", self.max_concurrent_hashes, 1, 64),
            ("auth.max_waiting_logins", self.max_waiting_logins, 0, 10_000),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        Ok(())
    }
}

/// A random 256-bit token, hex.
pub fn token() -> String {
    let mut b = [0u8; 32];
    OsRng.fill_bytes(&mut b);
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// One logged-in user.
#[derive(Clone, Debug, PartialEq)]
pub struct Session {
    /// Login name.
    pub user: String,
    /// Role at login (the API uses the stored one at every request).
    pub role: Role,
    /// The user's generation at login (see [`crate::users::User::generation`]).
    pub generation: i64,
    /// The CSRF token state-changing requests must carry.
    pub csrf: String,
    /// Login time, s.
    pub created_s: f64,
    /// Last request, s.
    pub last_s: f64,
}

/// The live sessions.
#[derive(Debug, Default)]
pub struct Sessions {
    settings: AuthSettings,
    by_token: HashMap<String, Session>,
}

impl Sessions {
    /// No sessions yet.
    pub fn new(settings: AuthSettings) -> Self {
        Self { settings, by_token: HashMap::new() }
    }

    /// A new session for `user` (at its `generation`); returns its token.
    pub fn create(&mut self, user: &str, role: Role, generation: i64, now_s: f64) -> (String, Session) {
        self.expire(now_s);
        let s = Session { user: user.into(), role, generation, csrf: token(), created_s: now_s, last_s: now_s };
        let t = token();
        self.by_token.insert(t.clone(), s.clone());
        (t, s)
    }

    /// The session of `token` if it is live (and marks it used).
    pub fn touch(&mut self, token: &str, now_s: f64) -> Option<Session> {
        self.expire(now_s);
        let s = self.by_token.get_mut(token)?;
        s.last_s = now_s;
        Some(s.clone())
    }

    /// The session of `token` if it is live, without marking it used (a live stream's check:
    /// only the user's requests keep a session from idling out).
    pub fn live(&mut self, token: &str, now_s: f64) -> Option<Session> {
        self.expire(now_s);
        self.by_token.get(token).cloned()
    }

    /// Ends the session of `token`.
    pub fn remove(&mut self, token: &str) -> bool {
        self.by_token.remove(token).is_some()
    }

    /// Live sessions.
    pub fn len(&self) -> usize {
        self.by_token.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.by_token.is_empty()
    }

    fn expire(&mut self, now_s: f64) {
        let a = self.settings;
        self.by_token
            .retain(|_, s| now_s - s.last_s <= a.idle_timeout_s && now_s - s.created_s <= a.absolute_timeout_s);
    }
}

/// Failed-login counting: per known user name (a backoff) and per client address for unknown
/// names (a lockout); see the module doc.
#[derive(Debug, Default)]
pub struct LoginLimiter {
    settings: AuthSettings,
    /// Failure times per known user name, oldest first.
    names: HashMap<String, VecDeque<f64>>,
    /// Failure times of unknown names per client address, oldest first.
    addresses: HashMap<String, VecDeque<f64>>,
}

/// A login attempt under way: counted as a failure until [`LoginLimiter::succeeded`] or
/// [`LoginLimiter::abandon`] (an attempt just dropped — a wrong password, a client gone —
/// stays counted).
#[derive(Debug)]
#[must_use]
pub struct Attempt {
    name: String,
    address: String,
    /// Counted against the name (a known user) rather than the address.
    known: bool,
    t_s: f64,
}

/// Beyond this many failures past `max_failures` the backoff is at its cap anyway
/// (2^16 s > the largest `max_backoff_s`): older ones need not be kept.
const BACKOFF_STEPS: usize = 16;

impl LoginLimiter {
    /// Nothing counted yet.
    pub fn new(settings: AuthSettings) -> Self {
        Self { settings, names: HashMap::new(), addresses: HashMap::new() }
    }

    /// Starts an attempt for `name` (`known`: the account exists) from `address` at `now_s`,
    /// counting it as a failure straight away; or the seconds to wait when it is refused.
    pub fn begin(&mut self, name: &str, known: bool, address: &str, now_s: f64) -> Result<Attempt, f64> {
        let AuthSettings { max_failures, window_s, max_backoff_s, .. } = self.settings;
        let (map, key, keep) = if known {
            (&mut self.names, name, max_failures + BACKOFF_STEPS)
        } else {
            (&mut self.addresses, address, max_failures)
        };
        if let Some(q) = map.get_mut(key) {
            while q.front().is_some_and(|t| now_s - t > window_s) {
                q.pop_front();
            }
            if q.len() >= max_failures {
                let wait = if known {
                    let beyond = i32::try_from(q.len() - max_failures).unwrap_or(i32::MAX);
                    let backoff = 2f64.powi(beyond).min(max_backoff_s);
                    q.back().map_or(0.0, |last| last + backoff - now_s)
                } else {
                    q.front().map_or(0.0, |first| first + window_s - now_s)
                };
                if wait > 0.0 {
                    return Err(wait);
                }
            }
        }
        if map.len() >= 100_000 && !map.contains_key(key) {
            // A flood of distinct addresses: forget the lot rather than grow without bound.
            map.clear();
        }
        let q = map.entry(key.to_owned()).or_default();
        q.push_back(now_s);
        while q.len() > keep {
            q.pop_front();
        }
        Ok(Attempt { name: name.into(), address: address.into(), known, t_s: now_s })
    }

    /// The attempt logged in: clears its name's and its address's failures.
    pub fn succeeded(&mut self, a: Attempt) {
        self.names.remove(&a.name);
        self.addresses.remove(&a.address);
    }

    /// The attempt was not decided (database down, server busy): it does not count.
    pub fn abandon(&mut self, a: Attempt) {
        let (map, key) = if a.known { (&mut self.names, &a.name) } else { (&mut self.addresses, &a.address) };
        if let Some(q) = map.get_mut(key)
            && let Some(i) = q.iter().rposition(|t| *t == a.t_s)
        {
            q.remove(i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_end_when_idle_or_old_and_tokens_are_random() {
        let s = AuthSettings { idle_timeout_s: 100.0, absolute_timeout_s: 250.0, ..AuthSettings::default() };
        let mut sessions = Sessions::new(s);
        let (t, sess) = sessions.create("op", Role::Operator, 7, 0.0);
        assert_eq!((t.len(), sess.generation), (64, 7));
        assert_ne!(t, sess.csrf);
        assert!(sessions.touch(&t, 90.0).is_some());
        assert!(sessions.touch(&t, 180.0).is_some(), "used at 90 s: still live at 180 s");
        assert!(sessions.touch(&t, 260.0).is_none(), "older than the absolute limit");
        let (t2, _) = sessions.create("op", Role::Operator, 7, 300.0);
        assert!(sessions.touch(&t2, 401.0).is_none(), "idle for longer than 100 s");
        let (t3, _) = sessions.create("v", Role::Viewer, 7, 500.0);
        assert!(sessions.remove(&t3) && sessions.touch(&t3, 500.0).is_none() && sessions.is_empty());
        assert!(sessions.touch("forged", 500.0).is_none());
    }

    #[test]
    fn a_liveness_check_does_not_keep_a_session_from_idling_out() {
        let s = AuthSettings { idle_timeout_s: 100.0, ..AuthSettings::default() };
        let mut sessions = Sessions::new(s);
        let (t, _) = sessions.create("op", Role::Operator, 0, 0.0);
        // A live stream checks every 2 s; only the request at 50 s counts as use.
        for i in 1..=74 {
            let now = f64::from(i) * 2.0;
            assert!(sessions.live(&t, now).is_some(), "live at {now} s");
            if i == 25 {
                sessions.touch(&t, now);
            }
        }
        assert!(sessions.live(&t, 150.0).is_some());
        assert!(sessions.live(&t, 151.0).is_none(), "idle since the request at 50 s");
        assert!(sessions.touch(&t, 151.0).is_none());
    }

    #[test]
    fn every_setting_is_checked_by_name() {
        AuthSettings::default().validate().unwrap();
        let d = AuthSettings::default();
        for (bad, key) in [
            (AuthSettings { max_failures: 0, ..d }, "auth.max_failures"),
            (AuthSettings { max_backoff_s: 0.5, ..d }, "auth.max_backoff_s"),
            (AuthSettings { max_backoff_s: f64::NAN, ..d }, "auth.max_backoff_s"),
            (AuthSettings { max_concurrent_hashes: 0, ..d }, "auth.max_concurrent_hashes"),
            (AuthSettings { max_waiting_logins: 100_000, ..d }, "auth.max_waiting_logins"),
        ] {
            assert!(bad.validate().unwrap_err().contains(key), "{key}");
        }
        let t: AuthSettings = serde_json::from_str(r#"{"max_backoff_s": 10.0}"#).unwrap();
        assert_eq!((t.max_backoff_s, t.max_concurrent_hashes, t.max_waiting_logins), (10.0, 2, 32));
    }

    fn limiter() -> LoginLimiter {
        LoginLimiter::new(AuthSettings {
            max_failures: 3,
            window_s: 60.0,
            max_backoff_s: 8.0,
            ..AuthSettings::default()
        })
    }

    #[test]
    fn a_known_name_backs_off_exponentially_up_to_max_backoff() {
        let mut l = limiter();
        for _ in 0..3 {
            drop(l.begin("op", true, "10.0.0.1", 0.0).unwrap());
        }
        // Past max_failures: 1 s, 2 s, 4 s, 8 s, then capped at 8 s, after the last failure.
        let mut last = 0.0;
        for backoff in [1.0, 2.0, 4.0, 8.0, 8.0, 8.0] {
            let wait = l.begin("op", true, "10.0.0.1", last + 0.25).unwrap_err();
            assert!((wait - (backoff - 0.25)).abs() < 1e-9, "{backoff}: {wait}");
            last += backoff;
            drop(l.begin("op", true, "10.0.0.1", last).unwrap());
        }
        assert!(l.begin("nurse", true, "10.0.0.1", last).is_ok(), "per name");
        assert!(l.begin("op", true, "10.0.0.1", last + 60.5).is_ok(), "all aged out of the window");
    }

    #[test]
    fn unknown_names_lock_the_address_but_never_a_known_name() {
        let mut l = limiter();
        for (i, t) in [0.0, 10.0, 20.0].into_iter().enumerate() {
            drop(l.begin(&format!("guess{i}"), false, "10.0.0.1", t).unwrap());
        }
        let wait = l.begin("guess9", false, "10.0.0.1", 30.0).unwrap_err();
        assert!((wait - 30.0).abs() < 1e-9, "the first failure leaves the window at 60 s: {wait}");
        assert!(l.begin("guess9", false, "10.0.0.2", 30.0).is_ok(), "per address");
        let op = l.begin("op", true, "10.0.0.1", 30.0).expect("a known name is not refused for the address");
        assert!(l.begin("guess9", false, "10.0.0.1", 61.0).is_ok(), "aged out");
        drop(op);
    }

    #[test]
    fn a_success_clears_the_name_and_the_address_and_an_abandoned_attempt_does_not_count() {
        let mut l = limiter();
        for i in 0..3 {
            drop(l.begin("op", true, "10.0.0.1", 0.0).unwrap());
            drop(l.begin(&format!("guess{i}"), false, "10.0.0.1", 0.0).unwrap());
        }
        assert!(l.begin("op", true, "10.0.0.1", 0.5).is_err() && l.begin("x", false, "10.0.0.1", 0.5).is_err());
        let ok = l.begin("op", true, "10.0.0.1", 1.0).unwrap();
        l.succeeded(ok);
        for _ in 0..3 {
            let a = l.begin("x", false, "10.0.0.1", 1.0).expect("the address was cleared");
            l.abandon(a);
            let a = l.begin("op", true, "10.0.0.1", 1.0).expect("the name was cleared");
            l.abandon(a);
        }
    }

    #[test]
    fn parallel_attempts_are_counted_before_the_check_so_at_most_max_failures_pass() {
        let mut l = limiter();
        // Ten attempts begin before any password check has ended.
        let started: Vec<Result<Attempt, f64>> = (0..10).map(|_| l.begin("op", true, "10.0.0.1", 5.0)).collect();
        assert_eq!(started.iter().filter(|a| a.is_ok()).count(), 3);
        let started: Vec<Result<Attempt, f64>> = (0..10).map(|_| l.begin("ghost", false, "10.0.0.1", 5.0)).collect();
        assert_eq!(started.iter().filter(|a| a.is_ok()).count(), 3);
    }
}
