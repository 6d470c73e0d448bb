//! Sessions and login rate limiting. Pure: time comes in as an argument (s); tokens come from
//! the OS's random source.
//!
//! * A session is a random 256-bit token (the `aorta_session` cookie: HttpOnly, SameSite=Strict)
//!   with its own random CSRF token, which every state-changing request must echo in the
//!   `X-CSRF-Token` header (a cross-site form cannot read it). Sessions end after
//!   `idle_timeout_s` without a request and after `absolute_timeout_s` in any case.
//! * Failed logins are counted per user name and per client address; after `max_failures` in
//!   `window_s` further attempts are refused (HTTP 429) until the oldest failure leaves the
//!   window — even with the right password.

use std::collections::{HashMap, VecDeque};

use argon2::password_hash::rand_core::{OsRng, RngCore};

use crate::users::Role;

/// Session and rate-limit settings (config `[service.auth]`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AuthSettings {
    /// A session unused this long ends, s.
    pub idle_timeout_s: f64,
    /// A session ends this long after login whatever happens, s.
    pub absolute_timeout_s: f64,
    /// Failed logins per user name or client address allowed in `window_s`.
    pub max_failures: usize,
    /// The rate-limit window, s.
    pub window_s: f64,
}

impl Default for AuthSettings {
    fn default() -> Self {
        Self { idle_timeout_s: 1800.0, absolute_timeout_s: 12.0 * 3600.0, max_failures: 5, window_s: 300.0 }
    }
}

impl AuthSettings {
    /// Checks every setting; errors name the key.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, lo, hi) in [
            ("auth.idle_timeout_s", self.idle_timeout_s, 10.0, 86_400.0),
            ("auth.absolute_timeout_s", self.absolute_timeout_s, 60.0, 7.0 * 86_400.0),
            ("auth.window_s", self.window_s, 1.0, 86_400.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(format!("{key} = {v} must be within [{lo}, {hi}]"));
            }
        }
        if !(1..=1000).contains(&self.max_failures) {
            return Err(format!("auth.max_failures = {} must be within [1, 1000]", self.max_failures));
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
    /// Role.
    pub role: Role,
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

    /// A new session for `user`; returns its token.
    pub fn create(&mut self, user: &str, role: Role, now_s: f64) -> (String, Session) {
        self.expire(now_s);
        let s = Session { user: user.into(), role, csrf: token(), created_s: now_s, last_s: now_s };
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

/// Failed-login counting per key (a user name, a client address).
#[derive(Debug, Default)]
pub struct LoginLimiter {
    settings: AuthSettings,
    failures: HashMap<String, VecDeque<f64>>,
}

impl LoginLimiter {
    /// Nothing counted yet.
    pub fn new(settings: AuthSettings) -> Self {
        Self { settings, failures: HashMap::new() }
    }

    /// Seconds until `key` may try again, when it is limited now.
    pub fn retry_after_s(&mut self, key: &str, now_s: f64) -> Option<f64> {
        let (max, window) = (self.settings.max_failures, self.settings.window_s);
        let q = self.failures.get_mut(key)?;
        while q.front().is_some_and(|t| now_s - t > window) {
            q.pop_front();
        }
        (q.len() >= max).then(|| q.front().map_or(0.0, |t| window - (now_s - t)).max(1.0))
    }

    /// Counts a failure of `key` at `now_s`.
    pub fn failed(&mut self, key: &str, now_s: f64) {
        let q = self.failures.entry(key.into()).or_default();
        q.push_back(now_s);
        // Bounded memory: only the last `max_failures` matter.
        while q.len() > self.settings.max_failures {
            q.pop_front();
        }
        if self.failures.len() > 100_000 {
            // A flood of distinct keys: forget the lot rather than grow without bound.
            self.failures.clear();
        }
    }

    /// A successful login clears `key`.
    pub fn succeeded(&mut self, key: &str) {
        self.failures.remove(key);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sessions_end_when_idle_or_old_and_tokens_are_random() {
        let s = AuthSettings { idle_timeout_s: 100.0, absolute_timeout_s: 250.0, ..AuthSettings::default() };
        let mut sessions = Sessions::new(s);
        let (t, sess) = sessions.create("op", Role::Operator, 0.0);
        assert_eq!(t.len(), 64);
        assert_ne!(t, sess.csrf);
        assert!(sessions.touch(&t, 90.0).is_some());
        assert!(sessions.touch(&t, 180.0).is_some(), "used at 90 s: still live at 180 s");
        assert!(sessions.touch(&t, 260.0).is_none(), "older than the absolute limit");
        let (t2, _) = sessions.create("op", Role::Operator, 300.0);
        assert!(sessions.touch(&t2, 401.0).is_none(), "idle for longer than 100 s");
        let (t3, _) = sessions.create("v", Role::Viewer, 500.0);
        assert!(sessions.remove(&t3) && sessions.touch(&t3, 500.0).is_none() && sessions.is_empty());
        assert!(sessions.touch("forged", 500.0).is_none());
        assert!(AuthSettings { max_failures: 0, ..s }.validate().unwrap_err().contains("auth.max_failures"));
    }

    #[test]
    fn the_limiter_refuses_after_max_failures_until_they_age_out() {
        let mut l = LoginLimiter::new(AuthSettings { max_failures: 3, window_s: 60.0, ..AuthSettings::default() });
        for t in [0.0, 10.0, 20.0] {
            assert!(l.retry_after_s("op", t).is_none());
            l.failed("op", t);
        }
        let wait = l.retry_after_s("op", 30.0).unwrap();
        assert!((wait - 30.0).abs() < 1e-9, "the first failure leaves the window at 60 s: {wait}");
        assert!(l.retry_after_s("other", 30.0).is_none(), "per key");
        assert!(l.retry_after_s("op", 61.0).is_none(), "aged out");
        l.failed("v", 0.0);
        l.succeeded("v");
        assert!(l.retry_after_s("v", 0.0).is_none());
    }
}
