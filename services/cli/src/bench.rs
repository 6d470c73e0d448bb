//! The benchmarks of `aorta bench` that belong to no one service, as JSON: `transport` (zenoh
//! round-trip latency and throughput on loopback), `frames` (one-way latency of an ultrasound
//! frame over iceoryx2 and zenoh, also part of `aorta bench perception`) and `sim` (the
//! simulator's frame rate).
//!
//! `transport` uses two topologies, both in this process over real TCP sockets on 127.0.0.1:
//! * `router` — two client sessions through a router session (how services talk in `aorta up`);
//! * `peer` — two peer sessions connected directly (no router).
//!
//! Latency: A publishes a ping, B's subscriber republishes it as a pong, A waits for it; the
//! round trip is timed per message. Throughput: A publishes with congestion control `Block` as
//! fast as it can and B counts arrivals.

use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use aorta_proto::KeySpace;
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

#[derive(clap::Args)]
pub struct FramesArgs {
    /// Frames per transport (after 20 warm-up frames).
    #[arg(long, default_value_t = 300)]
    frames: usize,
}

/// One-way latency percentiles, µs.
#[derive(Serialize)]
struct OneWay {
    transport: &'static str,
    frames: usize,
    median_us: f64,
    p99_us: f64,
    max_us: f64,
}

fn one_way(transport: &'static str, mut lat_us: Vec<f64>) -> OneWay {
    lat_us.sort_by(f64::total_cmp);
    OneWay {
        transport,
        frames: lat_us.len(),
        median_us: percentile(&lat_us, 0.5),
        p99_us: percentile(&lat_us, 0.99),
        max_us: lat_us.last().copied().unwrap_or(f64::NAN),
    }
}

/// Frames through iceoryx2: a publisher thread writes 512×512 pixels into a loaned sample at
/// 100 Hz stamped with a shared clock; the subscriber polls and takes the difference.
fn shm_frames(frames: usize) -> anyhow::Result<Vec<f64>> {
    use aorta_runtime::shm::{FrameHeader, FramePublisher, FrameSubscriber};
    let keys = KeySpace::new("bench", &format!("frames{}", std::process::id()))?;
    let start = Instant::now();
    let subscriber = FrameSubscriber::new(&keys)?;
    let k = keys.clone();
    let total = frames + 20;
    let publisher = std::thread::spawn(move || -> anyhow::Result<()> {
        let p = FramePublisher::new(&k)?;
        let pixels = vec![0x80u8; 512 * 512];
        std::thread::sleep(Duration::from_millis(100));
        for seq in 0..total as u64 {
            let h = FrameHeader {
                stamp_ns: start.elapsed().as_nanos() as u64,
                seq,
                width: 512,
                height: 512,
                ..Default::default()
            };
            p.send(&h, &pixels)?;
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    });
    let mut lat = Vec::with_capacity(total);
    let give_up = Instant::now() + Duration::from_secs(30);
    while lat.len() < total && Instant::now() < give_up {
        subscriber.drain(|h, px| {
            std::hint::black_box(px[px.len() - 1]);
            lat.push((start.elapsed().as_nanos() as u64).saturating_sub(h.stamp_ns) as f64 / 1e3);
        })?;
        std::hint::spin_loop();
    }
    publisher.join().map_err(|_| anyhow!("publisher thread panicked"))??;
    Ok(lat.split_off(lat.len().min(20)))
}

/// The same over zenoh between two sessions of this process (`topology` = peer or router).
async fn zenoh_frames(topology: &'static str, frames: usize) -> anyhow::Result<Vec<f64>> {
    let keys = KeySpace::new("bench", "frames")?;
    let key = keys.bench("frame")?;
    let port = free_port()?;
    let (router, a, b) = if topology == "router" {
        let r = open("router", Some(port), None).await?;
        (Some(r), open("client", None, Some(port)).await?, open("client", None, Some(port)).await?)
    } else {
        (None, open("peer", Some(port), None).await?, open("peer", None, Some(port)).await?)
    };
    let start = Instant::now();
    let lat = Arc::new(std::sync::Mutex::new(Vec::with_capacity(frames + 20)));
    let l = lat.clone();
    let _sub = b
        .declare_subscriber(key.clone())
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            if bytes.len() >= 8 {
                let stamp = u64::from_le_bytes(std::array::from_fn(|i| bytes[i]));
                let now = start.elapsed().as_nanos() as u64;
                if let Ok(mut v) = l.lock() {
                    v.push(now.saturating_sub(stamp) as f64 / 1e3);
                }
            }
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let publisher = a
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut pixels = vec![0x80u8; 512 * 512 + 8];
    for _ in 0..frames + 20 {
        pixels[..8].copy_from_slice(&(start.elapsed().as_nanos() as u64).to_le_bytes());
        publisher.put(pixels.clone()).await.map_err(|e| anyhow!("{e}"))?;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut v = lat.lock().map_err(|_| anyhow!("lock"))?.clone();
    for s in [Some(a), Some(b), router].into_iter().flatten() {
        let _ = s.close().await;
    }
    Ok(v.split_off(v.len().min(20)))
}

/// `aorta bench frames`.
pub fn run_frames(args: FramesArgs) -> anyhow::Result<ExitCode> {
    println!("{}", serde_json::to_string_pretty(&frames_report(args.frames)?)?);
    Ok(ExitCode::SUCCESS)
}

/// One-way latency of 512×512 frames over iceoryx2, zenoh peer and zenoh via a router (JSON).
pub fn frames_report(frames: usize) -> anyhow::Result<serde_json::Value> {
    let n = frames.max(10);
    eprintln!("bench frames: iceoryx2 shared memory …");
    let shm = one_way("iceoryx2 shared memory (zero-copy)", shm_frames(n)?);
    aorta_runtime::init_logging("warn,zenoh=error");
    let rt = crate::services::runtime()?;
    eprintln!("bench frames: zenoh peer-to-peer …");
    let peer = one_way("zenoh peer-to-peer, tcp/127.0.0.1", rt.block_on(zenoh_frames("peer", n))?);
    eprintln!("bench frames: zenoh via the router …");
    let routed = one_way("zenoh client → router → client, tcp/127.0.0.1", rt.block_on(zenoh_frames("router", n))?);
    let ratio = peer.median_us / shm.median_us;
    Ok(serde_json::json!({
        "benchmark": "frames",
        "frame": "512×512 8-bit (262 144 B), 100 frames/s, one-way publish → receive",
        "results": [shm, peer, routed],
        "zenoh_peer_over_shm_median": ratio,
    }))
}

#[derive(clap::Args)]
pub struct SimArgs {
    /// Frames to render (after 5 warm-up frames).
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Worker threads (default: every core).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Serialize)]
struct SimReport {
    benchmark: &'static str,
    width: usize,
    height: usize,
    lines: usize,
    threads: usize,
    frames: usize,
    frames_per_s: f64,
    latency_ms_median: f64,
    latency_ms_p99: f64,
}

fn sim_bench(args: SimArgs) -> anyhow::Result<SimReport> {
    let settings = aorta_sim::ScannerSettings::default();
    let (width, height, lines) = (settings.width_px, settings.height_px, settings.lines);
    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let mut sim = aorta_sim::Simulator::new(settings)?.with_threads(threads);
    let patient = aorta_sim::cohort::generate(1, 1).remove(0).patient;
    let c = patient.aorta_center(0.0);
    let frames = args.frames.max(10);
    let mut times = Vec::with_capacity(frames);
    let mut checksum = 0u64;
    for k in 0..frames + 5 {
        // A slow sweep across the aorta with breathing and pulse, as the robot would scan.
        let t = k as f64 / 30.0;
        let pose = aorta_sim::ProbePose::from_xyz_rxyz_deg([
            c[0] + 10.0 * (t * 0.7).sin(),
            5.0 * t.sin(),
            0.0,
            3.0 * t.cos(),
            0.0,
            5.0 * (t * 0.3).sin(),
        ])?;
        let t0 = Instant::now();
        let frame = sim.render_patient(&patient, &pose, 10.0, t, &aorta_sim::TissueState::default());
        if k >= 5 {
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        checksum = checksum.wrapping_add(frame.pixels.iter().map(|&p| u64::from(p)).sum::<u64>());
    }
    let total_s = times.iter().sum::<f64>() / 1e3;
    std::hint::black_box(checksum);
    times.sort_by(f64::total_cmp);
    Ok(SimReport {
        benchmark: "sim",
        width,
        height,
        lines,
        threads,
        frames,
        frames_per_s: frames as f64 / total_s,
        latency_ms_median: percentile(&times, 0.5),
        latency_ms_p99: percentile(&times, 0.99),
    })
}

#[derive(clap::Args)]
pub struct TransportArgs {
    /// Round trips per payload size for 64 B (256 KiB uses a tenth).
    #[arg(long, default_value_t = 2000)]
    iterations: usize,
    /// Messages per throughput run for 64 B (256 KiB uses a fiftieth).
    #[arg(long, default_value_t = 50_000)]
    messages: usize,
    /// Small counts, for smoke tests.
    #[arg(long)]
    quick: bool,
}

#[derive(Serialize)]
struct Latency {
    samples: usize,
    median_us: f64,
    p99_us: f64,
    min_us: f64,
    max_us: f64,
}

#[derive(Serialize)]
struct Throughput {
    messages: usize,
    received: u64,
    seconds: f64,
    msg_per_s: f64,
    mib_per_s: f64,
}

#[derive(Serialize)]
struct Case {
    topology: &'static str,
    payload_bytes: usize,
    round_trip: Latency,
    throughput: Throughput,
}

#[derive(Serialize)]
struct Report {
    benchmark: &'static str,
    zenoh: &'static str,
    transport: &'static str,
    cases: Vec<Case>,
}

/// `aorta bench transport`.
pub fn run_transport(args: TransportArgs) -> anyhow::Result<ExitCode> {
    aorta_runtime::init_logging("warn,zenoh=error");
    let rt = crate::services::runtime()?;
    let report = rt.block_on(transport(args))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

/// `aorta bench sim`.
pub fn run_sim(args: SimArgs) -> anyhow::Result<ExitCode> {
    let report = sim_bench(args)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

async fn open(mode: &str, listen: Option<u16>, connect: Option<u16>) -> anyhow::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).map_err(|e| anyhow!("{k}: {e}"));
    set(&mut c, "mode", format!("\"{mode}\""))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(
        &mut c,
        "listen/endpoints",
        match listen {
            Some(p) => format!("[\"tcp/127.0.0.1:{p}\"]"),
            None => "[]".into(),
        },
    )?;
    if let Some(p) = connect {
        set(&mut c, "connect/endpoints", format!("[\"tcp/127.0.0.1:{p}\"]"))?;
    }
    zenoh::open(c).await.map_err(|e| anyhow!("opening a {mode} session: {e}"))
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    aorta_runtime::percentile(sorted, q).unwrap_or(f64::NAN)
}

async fn measure(
    topology: &'static str,
    a: &zenoh::Session,
    b: &zenoh::Session,
    keys: &KeySpace,
    payload_bytes: usize,
    iterations: usize,
    messages: usize,
) -> anyhow::Result<Case> {
    let ping = keys.bench("ping")?;
    let pong = keys.bench("pong")?;
    let flood = keys.bench("flood")?;

    // B echoes pings back as pongs.
    let echo = b
        .declare_publisher(pong.clone())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let _echo_sub = b
        .declare_subscriber(ping.clone())
        .callback(move |s| {
            let _ = echo.put(s.payload().clone()).wait();
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let (tx, rx) = std::sync::mpsc::sync_channel::<()>(16);
    let _pong_sub = a
        .declare_subscriber(pong)
        .callback(move |_| {
            let _ = tx.try_send(());
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let pinger = a
        .declare_publisher(ping)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow!("{e}"))?;
    tokio::time::sleep(Duration::from_millis(300)).await; // let declarations propagate

    let payload = vec![0xA5u8; payload_bytes];
    let warmup = (iterations / 10).max(5);
    let mut rtts = Vec::with_capacity(iterations);
    // The round trip is timed on a blocking thread so the async runtime's scheduling does not
    // add to it.
    let rx = tokio::task::spawn_blocking(move || -> anyhow::Result<(Vec<f64>, std::sync::mpsc::Receiver<()>)> {
        for i in 0..warmup + iterations {
            let t0 = Instant::now();
            pinger.put(payload.clone()).wait().map_err(|e| anyhow!("{e}"))?;
            rx.recv_timeout(Duration::from_secs(5)).context("pong lost (5 s)")?;
            if i >= warmup {
                rtts.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
        Ok((rtts, rx))
    })
    .await??;
    let (mut rtts, _rx) = rx;
    rtts.sort_by(f64::total_cmp);
    let round_trip = Latency {
        samples: rtts.len(),
        median_us: percentile(&rtts, 0.5),
        p99_us: percentile(&rtts, 0.99),
        min_us: rtts.first().copied().unwrap_or(f64::NAN),
        max_us: rtts.last().copied().unwrap_or(f64::NAN),
    };

    let received = Arc::new(AtomicU64::new(0));
    let counter = received.clone();
    let _flood_sub = b
        .declare_subscriber(flood.clone())
        .callback(move |_| {
            counter.fetch_add(1, Ordering::Relaxed);
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let flooder =
        a.declare_publisher(flood).congestion_control(CongestionControl::Block).await.map_err(|e| anyhow!("{e}"))?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let payload = zenoh::bytes::ZBytes::from(vec![0x5Au8; payload_bytes]);
    let t0 = Instant::now();
    for _ in 0..messages {
        flooder.put(payload.clone()).await.map_err(|e| anyhow!("{e}"))?;
    }
    let give_up = Instant::now() + Duration::from_secs(20);
    while received.load(Ordering::Relaxed) < messages as u64 && Instant::now() < give_up {
        tokio::time::sleep(Duration::from_micros(200)).await;
    }
    let seconds = t0.elapsed().as_secs_f64();
    let got = received.load(Ordering::Relaxed);
    let throughput = Throughput {
        messages,
        received: got,
        seconds,
        msg_per_s: got as f64 / seconds,
        mib_per_s: got as f64 * payload_bytes as f64 / seconds / (1024.0 * 1024.0),
    };
    Ok(Case { topology, payload_bytes, round_trip, throughput })
}

async fn transport(args: TransportArgs) -> anyhow::Result<Report> {
    let (iterations, messages) = if args.quick { (50, 500) } else { (args.iterations.max(10), args.messages.max(50)) };
    let keys = KeySpace::new("bench", "transport")?;
    let sizes = [64usize, 256 * 1024];
    let mut cases = Vec::new();

    let port = free_port()?;
    let router = open("router", Some(port), None).await?;
    let a = open("client", None, Some(port)).await?;
    let b = open("client", None, Some(port)).await?;
    for &size in &sizes {
        let (it, n) =
            if size > 1024 { ((iterations / 10).max(10), (messages / 50).max(20)) } else { (iterations, messages) };
        eprintln!("bench transport: router, {size} B …");
        cases.push(measure("router", &a, &b, &keys, size, it, n).await?);
    }
    for s in [a, b, router] {
        let _ = s.close().await;
    }

    let port = free_port()?;
    let a = open("peer", Some(port), None).await?;
    let b = open("peer", None, Some(port)).await?;
    for &size in &sizes {
        let (it, n) =
            if size > 1024 { ((iterations / 10).max(10), (messages / 50).max(20)) } else { (iterations, messages) };
        eprintln!("bench transport: peer-to-peer, {size} B …");
        cases.push(measure("peer", &a, &b, &keys, size, it, n).await?);
    }
    for s in [a, b] {
        let _ = s.close().await;
    }
    Ok(Report { benchmark: "transport", zenoh: "1.10.2", transport: "tcp/127.0.0.1", cases })
}
