//! Message counters per topic, and rate-limited warnings for rejected messages.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The `q`-quantile of ascending `sorted` values by nearest rank (`sorted[round((n − 1)·q)]`,
/// `q` in [0, 1]): a value that occurred, so a p99 of loop periods is a period that happened.
/// `None` for no values. Every percentile the project reports is this one.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let rank = (last as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted.get(rank.min(last)).copied()
}

/// Shortest interval between two warnings about the same key.
pub const WARN_INTERVAL: Duration = Duration::from_secs(1);

/// Counters for one key expression.
#[derive(Debug, Default)]
pub struct TopicCounters {
    /// Messages decoded, validated and delivered.
    pub accepted: AtomicU64,
    /// Messages dropped as malformed, invalid or oversize.
    pub rejected: AtomicU64,
    /// Messages dropped because the consumer's queue was full.
    pub overflowed: AtomicU64,
    /// Messages published.
    pub published: AtomicU64,
    last_warn: Mutex<Option<Instant>>,
    suppressed: AtomicU64,
}

impl TopicCounters {
    /// Snapshot `(accepted, rejected, overflowed, published)`.
    fn snapshot(&self) -> (u64, u64, u64, u64) {
        (
            self.accepted.load(Ordering::Relaxed),
            self.rejected.load(Ordering::Relaxed),
            self.overflowed.load(Ordering::Relaxed),
            self.published.load(Ordering::Relaxed),
        )
    }
}

/// Counters of one node, keyed by key expression.
#[derive(Debug, Default)]
pub struct NodeStats {
    topics: Mutex<BTreeMap<String, std::sync::Arc<TopicCounters>>>,
}

impl NodeStats {
    /// The counters of `key`, created on first use.
    pub fn topic(&self, key: &str) -> std::sync::Arc<TopicCounters> {
        let mut topics = self.topics.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        topics.entry(key.to_owned()).or_default().clone()
    }

    /// Total rejected messages over all keys.
    pub fn total_rejected(&self) -> u64 {
        self.each(|c| c.rejected.load(Ordering::Relaxed))
    }

    fn each(&self, f: impl Fn(&TopicCounters) -> u64) -> u64 {
        let topics = self.topics.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        topics.values().map(|c| f(c)).sum()
    }

    /// `(key, accepted, rejected, overflowed, published)` for every key, sorted by key.
    pub fn report(&self) -> Vec<(String, u64, u64, u64, u64)> {
        let topics = self.topics.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        topics
            .iter()
            .map(|(k, c)| {
                let (a, r, o, p) = c.snapshot();
                (k.clone(), a, r, o, p)
            })
            .collect()
    }
}

/// Counts a rejected message on `key` and logs it, at most once per [`WARN_INTERVAL`] per key
/// (with the number of rejections suppressed since the last warning).
pub fn reject(counters: &TopicCounters, key: &str, error: &dyn std::fmt::Display) {
    counters.rejected.fetch_add(1, Ordering::Relaxed);
    let now = Instant::now();
    let mut last = counters.last_warn.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let due = last.is_none_or(|t| now.duration_since(t) >= WARN_INTERVAL);
    if due {
        *last = Some(now);
        let suppressed = counters.suppressed.swap(0, Ordering::Relaxed);
        let total = counters.rejected.load(Ordering::Relaxed);
        tracing::warn!(key, total_rejected = total, suppressed, "dropped message: {error}");
    } else {
        counters.suppressed.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_values_that_occurred() {
        let v = [1.0, 2.0, 3.0, 4.0, 10.0];
        assert_eq!(percentile(&v, 0.5), Some(3.0));
        assert_eq!(percentile(&v, 0.99), Some(10.0));
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 0.6), Some(3.0), "rank round(4 · 0.6) = 2");
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[7.0], 2.0), Some(7.0), "q is clamped");
    }

    #[test]
    fn counts_every_rejection_but_warns_rarely() {
        let stats = NodeStats::default();
        let c = stats.topic("k");
        for _ in 0..100 {
            reject(&c, "k", &"bad");
        }
        assert_eq!(c.rejected.load(Ordering::Relaxed), 100);
        assert_eq!(c.suppressed.load(Ordering::Relaxed), 99, "only the first was logged");
        assert_eq!(stats.total_rejected(), 100);
        assert!(std::sync::Arc::ptr_eq(&c, &stats.topic("k")));
    }
}
