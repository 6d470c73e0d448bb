//! The gateway under a login flood, as real processes (`aorta router`, `aorta gateway`) and
//! plain HTTP/1.1 clients: eight threads logging in with the right password as fast as the
//! gateway answers (argon2id, 19 MiB and tens of ms per hash) while an operator resets the
//! e-stop and reads the health. Before logins were hashed on a bounded blocking pool, the reset
//! went from 4 ms to 672 ms at the median (1.1 s at worst) and the gateway from 28 to 514 MB
//! (424 MB here with checks on tokio's blocking pool, before the fixed pool of crate::hashing
//! and its kept argon2 memory).
//! Prints the figures as JSON.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde_json::json;

mod common;
use common::web::{api, http, login};
use common::*;

fn percentile_ms(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    aorta_runtime::percentile(v, p).unwrap_or(f64::NAN)
}

#[test]
fn e_stop_and_health_stay_fast_under_a_login_flood() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (port, http_port) = (free_port(), free_port());
    let (site, cell) = ("it", "flood");
    let _router = router(port, site, cell, dir.path());
    let listen = format!("service.listen=127.0.0.1:{http_port}");
    let database = format!("service.database={}", dir.path().join("gateway.sqlite").display());
    let gateway = service("gateway", port, site, cell, &["--set", &listen, "--set", &database], dir.path());
    let first = dir.path().join("first-operator.txt");
    let deadline = Instant::now() + Duration::from_secs(30);
    while !first.exists() || std::net::TcpStream::connect(("127.0.0.1", http_port)).is_err() {
        assert!(Instant::now() < deadline, "gateway not up:\n{}", gateway.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    let text = std::fs::read_to_string(&first).unwrap();
    let password = text.lines().find_map(|l| l.strip_prefix("password: ")).unwrap().to_owned();
    let session = login("127.0.0.1", http_port, "operator", &password);

    // (reset latencies, health latencies), ms.
    let measure = |n: usize| {
        let (mut reset, mut health) = (Vec::new(), Vec::new());
        for _ in 0..n {
            let t = Instant::now();
            let (status, body) = api("127.0.0.1", http_port, &session, "POST", "/api/estop/reset", None);
            reset.push(t.elapsed().as_secs_f64() * 1e3);
            assert_eq!(status, 200, "{body}");
            let t = Instant::now();
            let (status, _, _) = http(
                "127.0.0.1",
                http_port,
                &format!("GET /api/health HTTP/1.1\r\nHost: 127.0.0.1:{http_port}\r\nConnection: close\r\n\r\n"),
            );
            health.push(t.elapsed().as_secs_f64() * 1e3);
            assert_eq!(status, 200);
            std::thread::sleep(Duration::from_millis(20));
        }
        (reset, health)
    };
    let (mut reset_idle, mut health_idle) = measure(40);
    let rss_idle_kb = gateway.rss_kb();

    let stop = Arc::new(AtomicBool::new(false));
    let (logins, refused) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    let flood: Vec<_> = (0..8)
        .map(|_| {
            let (stop, logins, refused, password) = (stop.clone(), logins.clone(), refused.clone(), password.clone());
            std::thread::spawn(move || {
                let body = json!({ "username": "operator", "password": password }).to_string();
                let request = format!(
                    "POST /api/login HTTP/1.1\r\nHost: 127.0.0.1:{http_port}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                );
                while !stop.load(Ordering::Relaxed) {
                    let (status, _, _) = http("127.0.0.1", http_port, &request);
                    let counter = if status == 200 { &logins } else { &refused };
                    counter.fetch_add(1, Ordering::Relaxed);
                }
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let flood_started = Instant::now();
    let (mut reset_flood, mut health_flood) = measure(40);
    let rss_flood_kb = gateway.rss_kb();
    let flood_s = flood_started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    flood.into_iter().for_each(|t| t.join().unwrap());

    let figures = json!({
        "reset_ms": {
            "idle": { "p50": percentile_ms(&mut reset_idle, 0.5), "p95": percentile_ms(&mut reset_idle, 0.95), "max": percentile_ms(&mut reset_idle, 1.0) },
            "flood": { "p50": percentile_ms(&mut reset_flood, 0.5), "p95": percentile_ms(&mut reset_flood, 0.95), "max": percentile_ms(&mut reset_flood, 1.0) },
        },
        "health_ms": {
            "idle": { "p50": percentile_ms(&mut health_idle, 0.5), "max": percentile_ms(&mut health_idle, 1.0) },
            "flood": { "p50": percentile_ms(&mut health_flood, 0.5), "p95": percentile_ms(&mut health_flood, 0.95), "max": percentile_ms(&mut health_flood, 1.0) },
        },
        "logins_per_s": logins.load(Ordering::Relaxed) as f64 / flood_s,
        "logins_refused": refused.load(Ordering::Relaxed),
        "rss_mb": { "idle": rss_idle_kb as f64 / 1024.0, "flood": rss_flood_kb as f64 / 1024.0 },
    });
    println!("gateway under a login flood (8 clients): {figures}");
    let f = |path: &str| figures.pointer(path).and_then(serde_json::Value::as_f64).unwrap();
    assert!(f("/logins_per_s") > 1.0, "the flood ran: {figures}");
    // Generous bounds for a shared 2-core machine; before the fix the median alone was 672 ms.
    assert!(f("/reset_ms/flood/p50") < 150.0, "{figures}");
    assert!(f("/health_ms/flood/p50") < 150.0, "{figures}");
    assert!(f("/reset_ms/flood/max") < 1000.0, "{figures}");
    // Password checks run on two fixed threads, each with its argon2 memory kept (19 MiB): on
    // tokio's blocking pool, allocating per check, the gateway reached 424 MB here.
    assert!(f("/rss_mb/flood") < 150.0, "hashes are bounded in number, so is memory: {figures}");
}
