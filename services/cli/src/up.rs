//! `aorta up`: the whole system in loopback mode.
//!
//! Starts `aorta router` on `tcp/127.0.0.1:<port>` and every service as a child process of the
//! same binary connected to it, waits until every liveliness token `alive/<service>` is seen,
//! prints the service table, and then supervises: Ctrl-C (or SIGTERM) stops everything within
//! 2 s; a child that dies is restarted with a growing delay (0.5 s, 1 s, 2 s … 8 s) while the
//! others — the gateway, its dashboard and its e-stop included — keep running. A service that
//! dies `--max-restarts` times within 5 minutes is left down (the dashboard shows it red) and
//! `aorta up` exits non-zero at Ctrl-C; `--max-restarts 0` stops everything at the first death.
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
    /// Seconds to wait for the router to accept connections and for every service's liveliness
    /// token. A service whose process exits is reported at once; one that is only slow (a busy
    /// machine) is waited for this long.
    #[arg(long, default_value_t = 60.0)]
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
    /// Restarts of one service within 5 minutes before it is left down; 0 stops everything when
    /// any service dies.
    #[arg(long, default_value_t = 5)]
    max_restarts: usize,
}

/// When a service that died is started again: after 0.5 s, then twice as long each time up to
/// 8 s, at most `max_restarts` times within `window`.
#[derive(Clone, Debug)]
struct RestartPolicy {
    max_restarts: usize,
    window: Duration,
    first_delay: Duration,
    max_delay: Duration,
}

impl RestartPolicy {
    fn new(max_restarts: usize) -> Self {
        Self {
            max_restarts,
            window: Duration::from_secs(300),
            first_delay: Duration::from_millis(500),
            max_delay: Duration::from_secs(8),
        }
    }

    /// The delay before restarting a service that died at `now`, having been restarted at
    /// `earlier` (which it prunes to the window); `None`: leave it down.
    fn delay(&self, earlier: &mut Vec<Instant>, now: Instant) -> Option<Duration> {
        earlier.retain(|t| now.saturating_duration_since(*t) < self.window);
        if earlier.len() >= self.max_restarts {
            return None;
        }
        let doublings = u32::try_from(earlier.len()).unwrap_or(u32::MAX).min(16);
        Some(self.first_delay.saturating_mul(1 << doublings).min(self.max_delay))
    }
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

/// Where a supervised child is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Life {
    Running,
    /// Died; started again at this instant.
    Restarting(Instant),
    /// Died too often: left down.
    Abandoned,
}

struct Proc {
    name: &'static str,
    status: &'static str,
    child: Child,
    log: PathBuf,
    args: Vec<String>,
    life: Life,
    /// When it was restarted (within the policy's window).
    restarts: Vec<Instant>,
}

fn start_child(
    exe: &PathBuf,
    name: &str,
    args: &[String],
    log: &std::path::Path,
    append: bool,
) -> anyhow::Result<Child> {
    let out = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(log)
        .with_context(|| format!("cannot create {}", log.display()))?;
    let err = out.try_clone()?;
    Command::new(exe)
        .arg(name)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(out)
        .stderr(err)
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("cannot start {name}"))
}

fn spawn(
    exe: &PathBuf,
    name: &'static str,
    status: &'static str,
    args: &[String],
    log_dir: &std::path::Path,
) -> anyhow::Result<Proc> {
    let log = log_dir.join(format!("{name}.log"));
    let child = start_child(exe, name, args, &log, false)?;
    Ok(Proc { name, status, child, log, args: args.to_vec(), life: Life::Running, restarts: Vec::new() })
}

/// Starts `p` again, its log appended to.
fn respawn(exe: &PathBuf, p: &mut Proc, now: Instant) -> anyhow::Result<()> {
    use std::io::Write;
    if let Ok(mut f) = std::fs::OpenOptions::new().append(true).open(&p.log) {
        let _ = writeln!(f, "--- aorta up: restarting {} (restart {} within 5 min) ---", p.name, p.restarts.len() + 1);
    }
    p.child = start_child(exe, p.name, &p.args, &p.log, true)?;
    p.restarts.push(now);
    p.life = Life::Running;
    Ok(())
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

/// First running child that has exited, with its status.
fn exited(procs: &mut [Proc]) -> Option<(usize, std::process::ExitStatus)> {
    procs
        .iter_mut()
        .enumerate()
        .filter(|(_, p)| p.life == Life::Running)
        .find_map(|(i, p)| p.child.try_wait().ok().flatten().map(|s| (i, s)))
}

pub fn run(args: UpArgs) -> anyhow::Result<ExitCode> {
    aorta_runtime::init_logging("warn,zenoh=error");
    let rt = crate::services::runtime()?;
    rt.block_on(up(args))
}

async fn up(args: UpArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let settings = preflight(&args)?;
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
    let deadline = started + Duration::from_secs_f64(args.start_timeout_s);

    let mut router_args = common.clone();
    router_args.extend(["--listen".to_owned(), endpoint.clone()]);
    let mut procs = vec![spawn(&exe, aorta_router::service::NAME, aorta_router::STATUS, &router_args, &args.log_dir)?];
    // Our own observer session: a plain client, no liveliness token of its own.
    let mut observer = NodeConfig { site: args.site.clone(), cell: args.cell.clone(), ..Default::default() };
    observer.zenoh.connect = vec![endpoint.clone()];
    let keys = observer.keys();
    let session = open_observer(&observer, &mut procs, deadline, &args).await?;
    let (tx, mut alive_rx) = mpsc::unbounded_channel::<(String, bool)>();
    let liveliness = session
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

    let mut service_args = common;
    service_args.extend(["--connect".to_owned(), endpoint.clone()]);
    for s in Service::ALL {
        procs.push(spawn(&exe, s.name(), s.status(), &own_args(s, &service_args, &settings, &args), &args.log_dir)?);
    }
    if !wait_alive(&mut procs, &mut alive_rx, &shutdown, deadline, &args).await? {
        return Ok(ExitCode::from(130));
    }
    banner(&procs, &endpoint, keys.prefix(), started, &args);
    let code = supervise(&exe, &mut procs, &mut alive_rx, &shutdown, RestartPolicy::new(args.max_restarts)).await;
    let stopping = Instant::now();
    drop(liveliness);
    let _ = session.close().await;
    stop_all(&mut procs).await;
    println!("stopped in {:.2} s", stopping.elapsed().as_secs_f64());
    Ok(code)
}

/// Checks the arguments and the port, builds the dashboard when needed; returns the
/// per-service settings.
fn preflight(args: &UpArgs) -> anyhow::Result<Vec<(Service, String)>> {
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
    Ok(settings)
}

/// One service's command line: the common arguments, what the loopback cell needs of it, and
/// the user's `--set SERVICE.KEY=VALUE` for it.
fn own_args(s: Service, common: &[String], settings: &[(Service, String)], args: &UpArgs) -> Vec<String> {
    let mut own = common.to_vec();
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
    own
}

/// Opens the observer session once the router listens; fails naming the router's log when it
/// exits or does not listen before `deadline`.
async fn open_observer(
    observer: &NodeConfig,
    procs: &mut [Proc],
    deadline: Instant,
    args: &UpArgs,
) -> anyhow::Result<zenoh::Session> {
    let zconfig = observer.zenoh_config()?;
    loop {
        match zenoh::open(zconfig.clone()).await {
            Ok(s) => return Ok(s),
            Err(e) => {
                if let Some((i, status)) = exited(procs) {
                    let p = &procs[i];
                    bail!(
                        "{} failed to start ({status}); last log lines ({}):\n{}",
                        p.name,
                        p.log.display(),
                        tail(&p.log, 15)
                    );
                }
                if Instant::now() > deadline {
                    stop_all(procs).await;
                    bail!(
                        "router not reachable at {} after {:.1} s (--start-timeout-s), though its process is \
                         running ({e}); see {}",
                        observer.zenoh.connect.join(", "),
                        args.start_timeout_s,
                        procs[0].log.display()
                    );
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
    }
}

/// Waits until every process's liveliness token is seen; false on Ctrl-C (everything stopped).
/// Fails, naming the service and its log, when one exits or is not alive before `deadline`.
async fn wait_alive(
    procs: &mut [Proc],
    alive_rx: &mut mpsc::UnboundedReceiver<(String, bool)>,
    shutdown: &Shutdown,
    deadline: Instant,
    args: &UpArgs,
) -> anyhow::Result<bool> {
    let expected: BTreeSet<&str> = procs.iter().map(|p| p.name).collect();
    let mut alive: BTreeSet<String> = BTreeSet::new();
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    while !expected.iter().all(|n| alive.contains(*n)) {
        tokio::select! {
            _ = shutdown.wait() => { stop_all(procs).await; return Ok(false); }
            Some((name, up)) = alive_rx.recv() => { if up { alive.insert(name); } else { alive.remove(&name); } }
            _ = tick.tick() => {}
        }
        if let Some((i, status)) = exited(procs) {
            let (name, log) = (procs[i].name, procs[i].log.clone());
            stop_all(procs).await;
            bail!("{name} failed to start ({status}); last log lines ({}):\n{}", log.display(), tail(&log, 15));
        }
        if Instant::now() > deadline {
            let missing: Vec<&str> = expected.iter().copied().filter(|n| !alive.contains(*n)).collect();
            stop_all(procs).await;
            bail!(
                "no liveliness token after {:.1} s (--start-timeout-s) from: {} (still running; logs in {})",
                args.start_timeout_s,
                missing.join(", "),
                args.log_dir.display()
            );
        }
    }
    Ok(true)
}

/// The table of services, the dashboard's address and, once, the first operator's credentials.
fn banner(procs: &[Proc], endpoint: &str, prefix: &str, started: Instant, args: &UpArgs) {
    println!("aorta up — loopback, router {endpoint}, prefix {prefix}");
    println!("{:<11} {:>7}  {:<6} WHAT", "SERVICE", "PID", "STATE");
    for p in procs {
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
}

/// Keeps the cell up until Ctrl-C: an exited process restarts after the policy's delay, or is
/// left down after too many restarts; with `--max-restarts 0` one exit stops everything.
async fn supervise(
    exe: &PathBuf,
    procs: &mut [Proc],
    alive_rx: &mut mpsc::UnboundedReceiver<(String, bool)>,
    shutdown: &Shutdown,
    policy: RestartPolicy,
) -> ExitCode {
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    loop {
        tokio::select! {
            // A Ctrl-C in the terminal reaches the children too: stopping wins over restarting.
            biased;
            _ = shutdown.wait() => {
                let abandoned: Vec<&str> = procs.iter().filter(|p| p.life == Life::Abandoned).map(|p| p.name).collect();
                if abandoned.is_empty() {
                    return ExitCode::SUCCESS;
                }
                eprintln!("aorta up: left down after too many restarts: {}", abandoned.join(", "));
                return ExitCode::FAILURE;
            }
            Some((name, up)) = alive_rx.recv() => {
                if !up {
                    eprintln!("aorta up: {name} lost its liveliness token");
                }
            }
            _ = tick.tick() => {
                let now = Instant::now();
                if !schedule_restarts(procs, &policy, now) {
                    return ExitCode::FAILURE;
                }
                for p in procs.iter_mut() {
                    if let Life::Restarting(at) = p.life && now >= at {
                        if let Err(e) = respawn(exe, p, now) {
                            eprintln!("aorta up: {e:#}; {} left down", p.name);
                            p.life = Life::Abandoned;
                        } else {
                            eprintln!("aorta up: {} restarted (pid {})", p.name, p.child.id().unwrap_or(0));
                        }
                    }
                }
            }
        }
    }
}

/// Decides, for every process that exited, when it restarts or that it stays down; false when
/// one exit stops everything (`--max-restarts 0`).
fn schedule_restarts(procs: &mut [Proc], policy: &RestartPolicy, now: Instant) -> bool {
    let mut go_on = true;
    while let Some((i, status)) = exited(procs) {
        let p = &mut procs[i];
        let last = tail(&p.log, 15);
        if policy.max_restarts == 0 {
            eprintln!(
                "aorta up: {} exited ({status}); stopping everything. Last log lines ({}):\n{last}",
                p.name,
                p.log.display()
            );
            p.life = Life::Abandoned;
            go_on = false;
            continue;
        }
        match policy.delay(&mut p.restarts, now) {
            Some(delay) => {
                eprintln!(
                    "aorta up: {} exited ({status}); restarting it in {:.1} s. Last log lines ({}):\n{last}",
                    p.name,
                    delay.as_secs_f64(),
                    p.log.display()
                );
                p.life = Life::Restarting(now + delay);
            }
            None => {
                eprintln!(
                    "aorta up: {} exited ({status}) after {} restarts within 5 min: left down, the rest keeps running \
                     (Ctrl-C stops everything). Last log lines ({}):\n{last}",
                    p.name,
                    policy.max_restarts,
                    p.log.display()
                );
                p.life = Life::Abandoned;
            }
        }
    }
    go_on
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

    #[test]
    fn restarts_back_off_and_stop_after_the_limit_within_the_window() {
        let policy = RestartPolicy::new(4);
        let t0 = Instant::now();
        let mut earlier = Vec::new();
        let mut delays = Vec::new();
        for k in 0..4 {
            let now = t0 + Duration::from_secs(k);
            delays.push(policy.delay(&mut earlier, now).unwrap().as_millis());
            earlier.push(now);
        }
        assert_eq!(delays, [500, 1000, 2000, 4000]);
        assert_eq!(policy.delay(&mut earlier, t0 + Duration::from_secs(5)), None, "4 restarts within 5 min");
        // Five minutes later the old restarts no longer count.
        assert_eq!(policy.delay(&mut earlier, t0 + Duration::from_secs(304)), Some(Duration::from_millis(500)));
        let mut many: Vec<Instant> = Vec::new();
        let long = RestartPolicy::new(100);
        for k in 0..20 {
            many.push(t0 + Duration::from_millis(k));
        }
        assert_eq!(long.delay(&mut many, t0 + Duration::from_secs(1)), Some(Duration::from_secs(8)), "capped");
        assert_eq!(RestartPolicy::new(0).delay(&mut Vec::new(), t0), None);
    }
}
