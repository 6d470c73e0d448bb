//! `aorta-soak`: a bounded soak of the loopback system (`integration/soak`, not in CI).
//!
//! Runs `aorta up`, then back-to-back exams over zenoh for `--minutes`, and reports as JSON:
//! exam outcomes and durations, each service's resident memory after the first exam and at the
//! end (growth), and messages lost on the way to a subscriber (gaps in the sequence numbers of
//! `robot/state`, `mpc/safety` and `perception/aorta`, which count messages; `planner/status`
//! numbers planner ticks). Progress goes to stderr, one line per exam.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, NodeConfig, QueryError, Shutdown};
use clap::Parser;
use serde_json::{Value, json};

#[derive(Parser)]
#[command(
    name = "aorta-soak",
    about = "Back-to-back simulated exams on `aorta up`; memory, drops and outcomes as JSON"
)]
struct Args {
    /// How long to run exams, minutes.
    #[arg(long, default_value_t = 30.0)]
    minutes: f64,
    /// The `aorta` binary (default: `aorta` next to this one).
    #[arg(long)]
    aorta: Option<PathBuf>,
    /// Working directory for `aorta up` (logs, exam records, recordings).
    #[arg(long, default_value = ".aorta/soak")]
    dir: PathBuf,
    /// Where to write the summary JSON (also printed).
    #[arg(long, default_value = ".aorta/soak/soak.json")]
    out: PathBuf,
    /// Zenoh router port of the soaked system.
    #[arg(long, default_value_t = 17447)]
    port: u16,
    /// Keep the recorder's MCAP files (≈ 70 MB per exam: 30 minutes fill ≈ 14 GB); by default
    /// their count and size go into the summary and the files are deleted.
    #[arg(long)]
    keep_recordings: bool,
}

/// Sequence-number bookkeeping of one topic at the subscriber.
#[derive(Default)]
struct Gaps {
    received: u64,
    lost: u64,
    restarts: u64,
    last: Option<u64>,
}

impl Gaps {
    fn see(&mut self, seq: u64) {
        self.received += 1;
        match self.last {
            Some(last) if seq > last => self.lost += seq - last - 1,
            Some(_) => self.restarts += 1,
            None => {}
        }
        self.last = Some(seq);
    }
}

type GapTable = Arc<Mutex<BTreeMap<&'static str, Gaps>>>;

fn count(table: &GapTable, topic: &'static str, header: &Option<v1::Header>) {
    if let (Ok(mut t), Some(h)) = (table.lock(), header) {
        t.entry(topic).or_default().see(h.seq);
    }
}

/// Resident memory of a process, kB.
fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()?.parse().ok())
}

/// Starts `aorta up` and returns it with the (service, pid) table it prints.
fn start_up(aorta: &Path, dir: &Path, port: u16) -> anyhow::Result<(Child, Vec<(String, u32)>)> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let log_path = dir.join("up.log");
    let log = std::fs::File::create(&log_path)?;
    let child = Command::new(aorta)
        .current_dir(dir)
        .args(["up", "--port", &port.to_string(), "--site", "soak", "--cell", "cell0", "--no-dashboard-build"])
        .args(["--dashboard-port", &(port + 1).to_string(), "--start-timeout-s", "60"])
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot run {}", aorta.display()))?;
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        if text.contains("services alive") {
            let pids = text
                .lines()
                .filter_map(|l| {
                    let f: Vec<&str> = l.split_whitespace().collect();
                    (f.len() >= 4 && f[2] == "alive").then(|| Some((f[0].to_owned(), f[1].parse().ok()?))).flatten()
                })
                .collect();
            return Ok((child, pids));
        }
        if Instant::now() > deadline {
            bail!("aorta up not ready after 120 s:\n{text}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

async fn run_exam(
    node: &Node,
    reports: &mut tokio::sync::mpsc::Receiver<v1::ExamReport>,
    n: usize,
) -> anyhow::Result<v1::ExamReport> {
    let command = v1::ExamCommand {
        header: Some(v1::Header { stamp_ns: aorta_runtime::now_ns(), seq: n as u64, frame_id: String::new() }),
        requested_by: "soak".into(),
        command: Some(v1::exam_command::Command::Start(v1::StartExam {
            patient_pseudonym: format!("SOAK-{n:04}"),
            options: None,
        })),
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let id = loop {
        match node.query::<v1::ExamCommand, v1::ExamReply>(Topic::ExamCommand, &command, Duration::from_secs(5)).await {
            Ok(r) if r.accepted => break r.exam_id,
            // Between exams the planner retracts; it refuses until the last exam has ended.
            Ok(r) if Instant::now() < deadline => tracing::debug!("start refused: {}", r.message),
            Ok(r) => bail!("exam {n} refused for 60 s: {}", r.message),
            Err(QueryError::NoReply(_)) if Instant::now() < deadline => {}
            Err(e) => bail!("exam {n}: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    let wait = tokio::time::timeout(Duration::from_secs(300), async {
        while let Some(r) = reports.recv().await {
            if r.exam_id == id {
                return Some(r);
            }
        }
        None
    });
    wait.await.ok().flatten().with_context(|| format!("no report of exam {n} ({id}) within 300 s"))
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    aorta_runtime::percentile(v, p).unwrap_or(f64::NAN)
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("aorta-soak: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: Args) -> anyhow::Result<ExitCode> {
    if !(args.minutes > 0.0 && args.minutes <= 24.0 * 60.0) {
        bail!("--minutes must be in (0, 1440]");
    }
    let aorta = match args.aorta {
        Some(a) => a,
        None => std::env::current_exe()?.with_file_name("aorta"),
    };
    let (mut up, pids) = start_up(&aorta, &args.dir, args.port)?;
    eprintln!("aorta-soak: {} processes up ({}); exams for {} min", pids.len(), args.dir.display(), args.minutes);
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let result = rt.block_on(async {
        let mut config = NodeConfig { site: "soak".into(), cell: "cell0".into(), ..Default::default() };
        config.zenoh.connect = vec![format!("tcp/127.0.0.1:{}", args.port)];
        let node = Node::start("soak", &config, Shutdown::new()).await?;
        let gaps: GapTable = Arc::default();
        let (g1, g2, g3) = (gaps.clone(), gaps.clone(), gaps.clone());
        let _a = node.subscribe(Topic::RobotState, move |m: v1::RobotState| count(&g1, "robot/state", &m.header)).await?;
        let _b = node.subscribe(Topic::SafetyStatus, move |m: v1::SafetyStatus| count(&g2, "mpc/safety", &m.header)).await?;
        let _c =
            node.subscribe(Topic::AortaMeasurement, move |m: v1::AortaMeasurement| count(&g3, "perception/aorta", &m.header)).await?;
        let (_r, mut reports) = node.subscribe_queue::<v1::ExamReport>(Topic::ExamReport, 16).await?;

        let t0 = Instant::now();
        let until = t0 + Duration::from_secs_f64(args.minutes * 60.0);
        let mut outcomes: BTreeMap<String, u64> = BTreeMap::new();
        let (mut durations, mut diameters) = (Vec::new(), Vec::new());
        let mut rss_first: BTreeMap<String, u64> = BTreeMap::new();
        let mut rss_max: BTreeMap<String, u64> = BTreeMap::new();
        let mut n = 0;
        while Instant::now() < until {
            n += 1;
            let r = run_exam(&node, &mut reports, n).await?;
            let outcome = v1::ExamOutcome::try_from(r.outcome).map_or("unknown".into(), |o| format!("{o:?}").to_lowercase());
            *outcomes.entry(outcome.clone()).or_default() += 1;
            let secs = r.finished_ns.saturating_sub(r.started_ns) as f64 * 1e-9;
            durations.push(secs);
            if r.outcome == v1::ExamOutcome::Measured as i32 {
                diameters.push(r.mec_diameter_mm);
            }
            for (name, pid) in &pids {
                if let Some(kb) = rss_kb(*pid) {
                    rss_first.entry(name.clone()).or_insert(kb);
                    let m = rss_max.entry(name.clone()).or_default();
                    *m = (*m).max(kb);
                }
            }
            eprintln!(
                "[{:6.1} min] exam {n:4}: {outcome:<10} {secs:5.1} s  MEC {:5.2} mm  {}",
                t0.elapsed().as_secs_f64() / 60.0,
                r.mec_diameter_mm,
                if r.reason.is_empty() { String::new() } else { format!("({})", r.reason) }
            );
        }
        let rss_last: BTreeMap<String, u64> = pids.iter().filter_map(|(name, pid)| Some((name.clone(), rss_kb(*pid)?))).collect();
        let memory: BTreeMap<&String, Value> = rss_last
            .iter()
            .map(|(name, last)| {
                let first = rss_first.get(name).copied().unwrap_or(*last);
                (name, json!({ "after_first_exam_kb": first, "end_kb": last, "max_kb": rss_max.get(name), "growth_kb": *last as i64 - first as i64 }))
            })
            .collect();
        let dropped: BTreeMap<&str, Value> = gaps
            .lock()
            .map_err(|_| anyhow::anyhow!("gap table poisoned"))?
            .iter()
            .map(|(t, g)| (*t, json!({ "received": g.received, "lost": g.lost, "lost_fraction": g.lost as f64 / (g.received + g.lost).max(1) as f64, "seq_restarts": g.restarts })))
            .collect();
        let mean = diameters.iter().sum::<f64>() / diameters.len().max(1) as f64;
        let sd = (diameters.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diameters.len().max(1) as f64).sqrt();
        node.close().await;
        Ok::<Value, anyhow::Error>(json!({
            "minutes": t0.elapsed().as_secs_f64() / 60.0,
            "exams": n,
            "outcomes": outcomes,
            "exam_duration_s": { "p50": percentile(&mut durations.clone(), 0.5), "p95": percentile(&mut durations.clone(), 0.95), "max": percentile(&mut durations, 1.0) },
            "mec_diameter_mm": { "mean": mean, "sd": sd, "n": diameters.len() },
            "memory": memory,
            "dropped": dropped,
        }))
    });
    if let Some(pid) = rustix::process::Pid::from_raw(up.id() as i32) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::INT);
    }
    let exit = up.wait()?;
    let mut summary = result?;
    summary["aorta_up_exit"] = json!(exit.code());
    let recordings = args.dir.join(".aorta/recordings");
    let sizes: Vec<u64> = std::fs::read_dir(&recordings)
        .map(|d| d.filter_map(Result::ok).filter_map(|e| e.metadata().ok()).map(|m| m.len()).collect())
        .unwrap_or_default();
    summary["recordings"] =
        json!({ "files": sizes.len(), "bytes": sizes.iter().sum::<u64>(), "kept": args.keep_recordings });
    if !args.keep_recordings && recordings.is_dir() {
        std::fs::remove_dir_all(&recordings).with_context(|| format!("cannot delete {}", recordings.display()))?;
    }
    let text = serde_json::to_string_pretty(&summary)?;
    println!("{text}");
    if let Some(parent) = args.out.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(&args.out, text + "\n").with_context(|| format!("cannot write {}", args.out.display()))?;
    Ok(if exit.success() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
