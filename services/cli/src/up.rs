//! `aorta up`: the whole system in loopback mode.
//!
//! Starts `aorta router` on `tcp/127.0.0.1:<port>` and every service as a child process of the
//! same binary connected to it, waits until every liveliness token `alive/<service>` is seen,
//! prints the service table, and then supervises: Ctrl-C (or SIGTERM) stops everything within
//! 2 s; a child that dies stops the rest and makes `aorta up` exit non-zero naming it.
//!
//! Before it starts anything it builds the dashboard (`services/gateway/web/build`) when the
//! build is missing or older than its sources.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use aorta_runtime::{NodeConfig, Shutdown};
use tokio::process::{Child, Command};
use tokio::sync::mpsc;

use crate::services::Service;

/// How long children get to exit after SIGTERM before SIGKILL.
const STOP_GRACE: Duration = Duration::from_millis(1500);

#[derive(clap::Args)]
pub struct UpArgs {
    /// Router port on 127.0.0.1.
    #[arg(long, default_value_t = 7447)]
    port: u16,
    /// Site name.
    #[arg(long, default_value = aorta_proto::keys::DEFAULT_SITE)]
    site: String,
    /// Cell name.
    #[arg(long, default_value = aorta_proto::keys::DEFAULT_CELL)]
    cell: String,
    /// Seconds to wait for every service's liveliness token.
    #[arg(long, default_value_t = 10.0)]
    start_timeout_s: f64,
    /// Directory for one log file per service.
    #[arg(long, default_value = ".aorta/logs")]
    log_dir: PathBuf,
    /// Log filter passed to every service.
    #[arg(long, default_value = "info")]
    log: String,
    /// The gateway's HTTP port on 127.0.0.1.
    #[arg(long, default_value_t = 8080)]
    dashboard_port: u16,
    /// A setting for one service, `SERVICE.KEY=VALUE` (repeatable), e.g.
    /// `--set tracker.service.scenario=services/tracker/scenarios/reaching_human.toml`.
    #[arg(long = "set", value_name = "SERVICE.KEY=VALUE")]
    settings: Vec<String>,
    /// Do not build the dashboard, even when its build is missing or stale.
    #[arg(long)]
    no_dashboard_build: bool,
}

/// Splits `SERVICE.KEY=VALUE` into the service and its `KEY=VALUE`.
fn service_setting(s: &str) -> anyhow::Result<(Service, String)> {
    let (service, setting) = s
        .split_once('.')
        .filter(|(_, kv)| kv.contains('='))
        .with_context(|| format!("--set {s:?}: expected SERVICE.KEY=VALUE, e.g. tracker.service.rate_hz=50"))?;
    let svc = Service::ALL.into_iter().find(|x| x.name() == service).with_context(|| {
        let names: Vec<&str> = Service::ALL.iter().map(|x| x.name()).collect();
        format!("--set {s:?}: no service {service:?} (one of {})", names.join(", "))
    })?;
    Ok((svc, setting.to_owned()))
}

/// Newest modification time of the files under `path` (node_modules and dist excluded).
fn newest(path: &std::path::Path) -> Option<std::time::SystemTime> {
    let meta = std::fs::metadata(path).ok()?;
    if meta.is_file() {
        return meta.modified().ok();
    }
    std::fs::read_dir(path)
        .ok()?
        .filter_map(Result::ok)
        .filter(|e| !matches!(e.file_name().to_str(), Some("node_modules" | "dist")))
        .filter_map(|e| newest(&e.path()))
        .max()
}

/// Builds the dashboard the gateway will serve from `dist` when that is a source checkout's
/// build (`web/build` beside it) and missing or older than its sources.
fn build_dashboard(dist: &std::path::Path) -> anyhow::Result<()> {
    let Some(web) = dist.parent() else { return Ok(()) };
    let script = web.join("build");
    if !script.is_file() {
        return Ok(());
    }
    let built = std::fs::metadata(dist.join("index.html")).and_then(|m| m.modified()).ok();
    if built.is_some_and(|b| newest(web).is_none_or(|src| src <= b)) {
        return Ok(());
    }
    println!("aorta up: building the dashboard ({}) …", script.display());
    let status =
        std::process::Command::new(&script).status().with_context(|| format!("cannot run {}", script.display()))?;
    if !status.success() {
        bail!(
            "the dashboard build failed ({status}); fix it or run with --no-dashboard-build (the gateway then answers 503 on /)"
        );
    }
    Ok(())
}

struct Proc {
    name: &'static str,
    status: &'static str,
    child: Child,
    log: PathBuf,
}

fn spawn(
    exe: &PathBuf,
    name: &'static str,
    status: &'static str,
    args: &[String],
    log_dir: &std::path::Path,
) -> anyhow::Result<Proc> {
    let log = log_dir.join(format!("{name}.log"));
    let out = std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    let child = Command::new(exe)
        .arg(name)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(out)
        .stderr(err)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    Ok(Proc { name, status, child, log })
}

fn tail(path: &std::path::Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

fn terminate(p: &Proc) {
    if let Some(pid) = p.child.id().and_then(|id| rustix::process::Pid::from_raw(id as i32)) {
        let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    }
}

async fn stop_all(procs: &mut [Proc]) {
    // Services first, router last, so services leave cleanly while it still routes.
    for p in procs.iter().rev().filter(|p| p.name != "router") {
        terminate(p);
    }
    let deadline = Instant::now() + STOP_GRACE / 2;
    for p in procs.iter_mut().filter(|p| p.name != "router") {
        let left = deadline.saturating_duration_since(Instant::now());
        let _ = tokio::time::timeout(left, p.child.wait()).await;
    }
    for p in procs.iter().filter(|p| p.name == "router") {
        terminate(p);
    }
    let deadline = Instant::now() + STOP_GRACE / 2;
    for p in procs.iter_mut() {
        let left = deadline.saturating_duration_since(Instant::now());
        if tokio::time::timeout(left, p.child.wait()).await.is_err() {
            eprintln!("aorta up: {} did not stop in time; killing it", p.name);
            let _ = p.child.kill().await;
        }
    }
}

/// First child that has exited, with its status.
fn exited(procs: &mut [Proc]) -> Option<(usize, std::process::ExitStatus)> {
    procs.iter_mut().enumerate().find_map(|(i, p)| p.child.try_wait().ok().flatten().map(|s| (i, s)))
}

pub fn run(args: UpArgs) -> anyhow::Result<ExitCode> {
    aorta_runtime::init_logging("warn,zenoh=error");
    let rt = crate::services::runtime()?;
    rt.block_on(up(args))
}

async fn up(args: UpArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    aorta_proto::KeySpace::new(&args.site, &args.cell)?;
    if !(args.start_timeout_s.is_finite() && args.start_timeout_s > 0.0) {
        bail!("--start-timeout-s must be a positive number of seconds");
    }
    if let Err(e) = std::net::TcpListener::bind(("127.0.0.1", args.port)) {
        bail!("cannot use 127.0.0.1:{}: {e} (is another `aorta up` or zenohd running? pick another --port)", args.port);
    }
    let settings = args.settings.iter().map(|s| service_setting(s)).collect::<anyhow::Result<Vec<_>>>()?;
    if !args.no_dashboard_build {
        // The gateway's web root: a `--set gateway.service.web_root=…`, else its default.
        let web_root = settings
            .iter()
            .filter(|(svc, _)| *svc == Service::Gateway)
            .filter_map(|(_, kv)| kv.strip_prefix("service.web_root="))
            .next_back()
            .map_or_else(aorta_gateway::service::default_web_root, PathBuf::from);
        build_dashboard(&web_root)?;
    }
    std::fs::create_dir_all(&args.log_dir).with_context(|| format!("cannot create {}", args.log_dir.display()))?;
    let exe = std::env::current_exe().context("cannot find the aorta executable")?;
    let endpoint = format!("tcp/127.0.0.1:{}", args.port);
    let common = vec![
        "--site".to_owned(),
        args.site.clone(),
        "--cell".to_owned(),
        args.cell.clone(),
        "--log".to_owned(),
        args.log.clone(),
    ];
    let shutdown = Shutdown::with_signals().context("cannot install signal handlers")?;

    let mut procs = Vec::new();
    let mut router_args = common.clone();
    router_args.extend(["--listen".to_owned(), endpoint.clone()]);
    procs.push(spawn(&exe, aorta_router::service::NAME, aorta_router::STATUS, &router_args, &args.log_dir)?);

    // Our own observer session: a plain client, no liveliness token of its own.
    let mut observer = NodeConfig { site: args.site.clone(), cell: args.cell.clone(), ..Default::default() };
    observer.zenoh.connect = vec![endpoint.clone()];
    let keys = observer.keys();
    let zconfig = observer.zenoh_config()?;
    let deadline = started + Duration::from_secs_f64(args.start_timeout_s);
    let session = loop {
        match zenoh::open(zconfig.clone()).await {
            Ok(s) => break s,
            Err(e) => {
                if let Some((i, status)) = exited(&mut procs) {
                    let p = &procs[i];
                    bail!(
                        "{} failed to start ({status}); last log lines ({}):\n{}",
                        p.name,
                        p.log.display(),
                        tail(&p.log, 15)
                    );
                }
                if Instant::now() > deadline {
                    stop_all(&mut procs).await;
                    bail!(
                        "router failed to start: {endpoint} not reachable after {:.1} s ({e}); see {}",
                        args.start_timeout_s,
                        procs[0].log.display()
                    );
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    };

    let (tx, mut alive_rx) = mpsc::unbounded_channel::<(String, bool)>();
    let _liveliness = session
        .liveliness()
        .declare_subscriber(keys.alive_all())
        .history(true)
        .callback(move |sample| {
            if let Some((_, _, service)) = aorta_proto::KeySpace::parse_alive(sample.key_expr().as_str()) {
                let alive = sample.kind() == zenoh::sample::SampleKind::Put;
                let _ = tx.send((service.to_owned(), alive));
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("liveliness subscriber: {e}"))?;

    let mut service_args = common.clone();
    service_args.extend(["--connect".to_owned(), endpoint.clone()]);
    for s in Service::ALL {
        let mut own = service_args.clone();
        if s == Service::Perception {
            // Same host as the robot: frames through shared memory, zero-copy.
            own.extend(["--set".to_owned(), "service.frames=shm".to_owned()]);
        }
        if s == Service::Gateway {
            own.extend(["--set".to_owned(), format!("service.listen=127.0.0.1:{}", args.dashboard_port)]);
        }
        for (_, kv) in settings.iter().filter(|(svc, _)| *svc == s) {
            own.extend(["--set".to_owned(), kv.clone()]);
        }
        procs.push(spawn(&exe, s.name(), s.status(), &own, &args.log_dir)?);
    }

    let expected: BTreeSet<&str> = procs.iter().map(|p| p.name).collect();
    let mut alive: BTreeSet<String> = BTreeSet::new();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    while !expected.iter().all(|n| alive.contains(*n)) {
        tokio::select! {
            _ = shutdown.wait() => { stop_all(&mut procs).await; return Ok(ExitCode::from(130)); }
            Some((name, up)) = alive_rx.recv() => { if up { alive.insert(name); } else { alive.remove(&name); } }
            _ = tick.tick() => {}
        }
        if let Some((i, status)) = exited(&mut procs) {
            let (name, log) = (procs[i].name, procs[i].log.clone());
            stop_all(&mut procs).await;
            bail!("{name} failed to start ({status}); last log lines ({}):\n{}", log.display(), tail(&log, 15));
        }
        if Instant::now() > deadline {
            let missing: Vec<&str> = expected.iter().copied().filter(|n| !alive.contains(*n)).collect();
            stop_all(&mut procs).await;
            bail!(
                "not alive after {:.1} s: {} (logs in {})",
                args.start_timeout_s,
                missing.join(", "),
                args.log_dir.display()
            );
        }
    }

    println!("aorta up — loopback, router {endpoint}, prefix {}", keys.prefix());
    println!("{:<11} {:>7}  {:<6} WHAT", "SERVICE", "PID", "STATE");
    for p in &procs {
        println!("{:<11} {:>7}  {:<6} {}", p.name, p.child.id().unwrap_or(0), "alive", p.status);
    }
    println!(
        "all {} services alive after {:.2} s; logs in {}",
        procs.len(),
        started.elapsed().as_secs_f64(),
        args.log_dir.display()
    );
    println!(
        "dashboard: http://127.0.0.1:{port}/  (REST API under /api, OpenAPI at /api/openapi.json)",
        port = args.dashboard_port
    );
    // The gateway's first start made an operator: show its credentials once, then forget them.
    let first = aorta_gateway::service::first_operator_file(std::path::Path::new(
        &aorta_gateway::service::Settings::default().database,
    ));
    if let Ok(text) = std::fs::read_to_string(&first) {
        println!("first dashboard operator (shown once; add users with `aorta gateway user add`):");
        for line in text.lines() {
            println!("  {line}");
        }
        if let Err(e) = std::fs::remove_file(&first) {
            eprintln!("aorta up: cannot remove {}: {e}", first.display());
        }
    }
    println!("Ctrl-C stops everything.");

    let code = loop {
        tokio::select! {
            _ = shutdown.wait() => break ExitCode::SUCCESS,
            Some((name, up)) = alive_rx.recv() => {
                if !up {
                    eprintln!("aorta up: {name} lost its liveliness token");
                }
            }
            _ = tick.tick() => {
                if let Some((i, status)) = exited(&mut procs) {
                    let (name, log) = (procs[i].name, procs[i].log.clone());
                    eprintln!("aorta up: {name} exited ({status}); stopping everything. Last log lines ({}):\n{}", log.display(), tail(&log, 15));
                    break ExitCode::FAILURE;
                }
            }
        }
    };
    let stopping = Instant::now();
    drop(_liveliness);
    let _ = session.close().await;
    stop_all(&mut procs).await;
    println!("stopped in {:.2} s", stopping.elapsed().as_secs_f64());
    Ok(code)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_service_settings_name_a_service_and_a_key() {
        let (svc, kv) = service_setting("tracker.service.scenario=a.toml").unwrap();
        assert_eq!((svc, kv.as_str()), (Service::Tracker, "service.scenario=a.toml"));
        assert!(service_setting("robot=1").unwrap_err().to_string().contains("SERVICE.KEY=VALUE"));
        assert!(service_setting("tracker.service.rate_hz").unwrap_err().to_string().contains("SERVICE.KEY=VALUE"));
        let e = service_setting("dashboard.service.x=1").unwrap_err().to_string();
        assert!(e.contains("no service \"dashboard\"") && e.contains("gateway"), "{e}");
    }
}
