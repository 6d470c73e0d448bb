//! A fixed pool of threads for password checks. argon2id takes tens of milliseconds of CPU and
//! a 19 MiB block per check: on tokio's blocking pool each check may land on a new thread, and
//! glibc keeps each thread's freed block in that thread's arena (8 clients logging in grew the
//! gateway to 424 MB). Here the same few threads do every check, each in the working memory it
//! keeps (`users::password_matches`), so the memory is bounded by their number.

use std::sync::mpsc;
use std::sync::{Arc, Mutex, PoisonError};

type Job = Box<dyn FnOnce() + Send>;

/// The pool; dropping it lets its threads finish the queued checks and end.
pub struct HashPool {
    jobs: Mutex<mpsc::Sender<Job>>,
}

/// The pool is gone or its thread died mid-check.
#[derive(Debug, thiserror::Error)]
#[error("the password-check pool is not running")]
pub struct PoolGone;

impl HashPool {
    /// `threads` worker threads (at least one).
    pub fn new(threads: usize) -> std::io::Result<HashPool> {
        let (tx, rx) = mpsc::channel::<Job>();
        let rx = Arc::new(Mutex::new(rx));
        for i in 0..threads.max(1) {
            let rx = rx.clone();
            std::thread::Builder::new().name(format!("password-check-{i}")).spawn(move || {
                loop {
                    // The lock is held only while taking the next job.
                    let job = rx.lock().unwrap_or_else(PoisonError::into_inner).recv();
                    match job {
                        Ok(job) => job(),
                        Err(_) => return,
                    }
                }
            })?;
        }
        Ok(HashPool { jobs: Mutex::new(tx) })
    }

    /// Runs `f` on one of the pool's threads and returns what it returned.
    pub async fn run<T: Send + 'static>(&self, f: impl FnOnce() -> T + Send + 'static) -> Result<T, PoolGone> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let job: Job = Box::new(move || {
            let _ = tx.send(f());
        });
        self.jobs.lock().unwrap_or_else(PoisonError::into_inner).send(job).map_err(|_| PoolGone)?;
        rx.await.map_err(|_| PoolGone)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[tokio::test]
    async fn every_check_runs_on_one_of_the_pools_threads() {
        let pool = Arc::new(HashPool::new(2).unwrap());
        let mut names = std::collections::BTreeSet::new();
        let runs: Vec<_> = (0..16)
            .map(|_| {
                let pool = pool.clone();
                tokio::spawn(async move {
                    pool.run(|| std::thread::current().name().unwrap_or_default().to_owned()).await.unwrap()
                })
            })
            .collect();
        for r in runs {
            names.insert(r.await.unwrap());
        }
        assert!(!names.is_empty() && names.len() <= 2, "{names:?}");
        assert!(names.iter().all(|n| n.starts_with("password-check-")), "{names:?}");
    }
}
