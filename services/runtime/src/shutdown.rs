//! Graceful shutdown: one [`Shutdown`] per process, triggered by SIGINT, SIGTERM or code.

use tokio::sync::watch;

/// A cloneable shutdown signal. Every long-running task selects on [`Shutdown::wait`].
#[derive(Clone, Debug)]
pub struct Shutdown {
    tx: watch::Sender<bool>,
    rx: watch::Receiver<bool>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    /// A signal that only code triggers.
    pub fn new() -> Self {
        let (tx, rx) = watch::channel(false);
        Self { tx, rx }
    }

    /// A signal that SIGINT and SIGTERM also trigger. Must be called inside a tokio runtime.
    pub fn with_signals() -> std::io::Result<Self> {
        use tokio::signal::unix::{SignalKind, signal};
        let this = Self::new();
        let mut int = signal(SignalKind::interrupt())?;
        let mut term = signal(SignalKind::terminate())?;
        let tx = this.tx.clone();
        tokio::spawn(async move {
            let name = tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
            };
            tracing::info!("{name} received, shutting down");
            let _ = tx.send(true);
        });
        Ok(this)
    }

    /// Asks every task to stop.
    pub fn trigger(&self) {
        let _ = self.tx.send(true);
    }

    /// Whether shutdown was asked for.
    pub fn is_triggered(&self) -> bool {
        *self.rx.borrow()
    }

    /// Resolves once shutdown is asked for (immediately if it already was).
    pub async fn wait(&self) {
        let mut rx = self.rx.clone();
        // An error means every sender is gone, which also means: stop.
        let _ = rx.wait_for(|stop| *stop).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn trigger_wakes_waiters_and_is_sticky() {
        let s = Shutdown::new();
        assert!(!s.is_triggered());
        let waiter = {
            let s = s.clone();
            tokio::spawn(async move { s.wait().await })
        };
        s.trigger();
        tokio::time::timeout(std::time::Duration::from_secs(1), waiter).await.expect("waiter woke").expect("task ok");
        assert!(s.is_triggered());
        s.wait().await;
    }
}
