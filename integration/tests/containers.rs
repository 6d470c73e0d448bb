//! The clinic as containers: the image `deploy/docker/build-image` makes (`FROM scratch`, no
//! registry) running `deploy/docker/compose.yaml` unchanged — router, robot, perception, planner,
//! mpc, tracker, gateway and recorder each in its own container on a private bridge network
//! (10.77.0.0/24), mutual TLS over QUIC with the router's access control, certificates from
//! `aorta certs`, the exam records and recordings in volumes, the dashboard on 127.0.0.1 only.
//!
//! One test, in phases, checked from the host through the gateway's API and live stream (and a
//! `monitor` zenoh session over the bridge, for the robot's state stamps): the image built and its
//! size; the clinic up, every container healthy (health from the liveliness tokens); a whole exam
//! measured and compared with `aorta simulate-exam`, its MCAP downloaded and read back with the
//! `mcap` crate; the perception container killed mid-exam (the exam pauses) and started again (it
//! finishes); the control PC's containers cut off with `docker network disconnect` (the robot
//! holds, timed; the live stream shows the fault) and reconnected; `down` and `up` (the exam
//! history survives in the volumes); an intruder container with a certificate from another CA gets
//! no session. Everything it started is removed at the end — also when it fails — and the test
//! checks that no container, network or volume of it is left.
//!
//! Needs root and a running Docker daemon with `docker compose` or `docker-compose`:
//! `integration/run-tests` installs Debian's `docker.io` and `docker-compose` when missing and
//! starts the daemon when it is not running.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;
use std::time::{Duration, Instant};

use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::web::{Dashboard, Ws, assert_measured};
use common::*;

const ROUTER_IP: &str = "10.77.0.1";
/// The services of compose.yaml and the zenoh identity each runs as.
const SERVICES: [&str; 8] = ["router", "robot", "perception", "planner", "mpc", "tracker", "gateway", "recorder"];
/// The control PC's containers (deploy/clinic/control-pc).
const CONTROL_PC: [&str; 3] = ["planner", "mpc", "tracker"];
/// Their addresses in compose.yaml (reconnected with the same ones).
const CONTROL_PC_IPS: [&str; 3] = ["10.77.0.4", "10.77.0.6", "10.77.0.7"];

fn run(program: &str, args: &[&str]) -> Output {
    Command::new(program).args(args).output().unwrap_or_else(|e| panic!("{program} {args:?}: {e}"))
}

fn ok(program: &str, args: &[&str]) -> String {
    let out = run(program, args);
    assert!(out.status.success(), "{program} {args:?}: {}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// `docker compose` (the plugin) where present, else Debian's `docker-compose`.
fn compose_program() -> Vec<String> {
    let plugin = Command::new("docker").args(["compose", "version"]).output();
    if plugin.is_ok_and(|o| o.status.success()) {
        vec!["docker".into(), "compose".into()]
    } else {
        vec!["docker-compose".into()]
    }
}

/// The clinic's compose project; `down -v`, the intruder and the image removed when dropped.
struct Clinic {
    compose: Vec<String>,
    project: String,
    image: String,
    env: Vec<(String, String)>,
    intruder: String,
}

impl Clinic {
    fn compose(&self, args: &[&str]) -> Output {
        let file = repo().join("deploy/docker/compose.yaml");
        let mut c = Command::new(&self.compose[0]);
        c.args(&self.compose[1..]).arg("-f").arg(&file).args(["-p", &self.project]).args(args);
        c.envs(self.env.iter().map(|(k, v)| (k, v)));
        c.output().expect("compose")
    }

    fn compose_ok(&self, args: &[&str]) -> String {
        let out = self.compose(args);
        assert!(out.status.success(), "compose {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).trim().to_owned()
    }

    /// The container id of `service`.
    fn id(&self, service: &str) -> String {
        let id = self.compose_ok(&["ps", "-q", service]);
        assert!(!id.is_empty(), "no container for {service}");
        id
    }

    fn network(&self) -> String {
        format!("{}_clinic", self.project)
    }

    fn health(&self, service: &str) -> String {
        ok("docker", &["inspect", "--format", "{{if .State.Health}}{{.State.Health.Status}}{{end}}", &self.id(service)])
    }

    fn logs(&self, service: &str) -> String {
        let out = self.compose(&["logs", "--no-color", "--tail", "80", service]);
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr)
    }

    /// Where a named volume of the project lies on the host.
    fn volume_path(&self, volume: &str) -> PathBuf {
        let name = format!("{}_{volume}", self.project);
        PathBuf::from(ok("docker", &["volume", "inspect", "--format", "{{.Mountpoint}}", &name]))
    }

    /// What of the project is still there: containers, networks, volumes.
    fn leftovers(&self) -> Vec<String> {
        let label = format!("label=com.docker.compose.project={}", self.project);
        let mut left = Vec::new();
        for (what, args) in [
            ("container", vec!["ps", "-a", "-q", "--filter", &label]),
            ("network", vec!["network", "ls", "-q", "--filter", &label]),
            ("volume", vec!["volume", "ls", "-q", "--filter", &label]),
        ] {
            left.extend(ok("docker", &args).lines().map(|id| format!("{what} {id}")));
        }
        let intruder = run("docker", &["inspect", &self.intruder]);
        if intruder.status.success() {
            left.push(format!("container {}", self.intruder));
        }
        left
    }

    fn remove(&self) {
        let _ = run("docker", &["rm", "-f", &self.intruder]);
        let _ = self.compose(&["down", "-v", "--remove-orphans", "--timeout", "5"]);
        let _ = run("docker", &["rmi", "-f", &self.image]);
    }
}

impl Drop for Clinic {
    fn drop(&mut self) {
        self.remove();
    }
}

/// Makes the certificates readable by the image's `aorta` user (uid 10001), as deploy/README.md
/// tells an installer to.
fn chown_for_image(dir: &Path) {
    for entry in std::fs::read_dir(dir).unwrap() {
        std::os::unix::fs::chown(entry.unwrap().path(), Some(10001), Some(10001)).unwrap();
    }
}

#[test]
fn the_clinic_runs_as_containers_and_survives_kills_cuts_and_restarts() {
    assert!(rustix::process::geteuid().is_root(), "this test runs Docker containers as root (CI runs as root)");
    let info = run("docker", &["info", "--format", "{{.ServerVersion}}"]);
    assert!(
        info.status.success(),
        "no running Docker daemon (integration/run-tests installs docker.io and starts it): {}",
        String::from_utf8_lossy(&info.stderr)
    );
    let t_test = Instant::now();
    let root = tempfile::tempdir().unwrap();
    let pid = std::process::id();
    let http_port = free_port();
    let certs_dir = root.path().join("certs");
    certs(&certs_dir, &["--router-name", ROUTER_IP]);
    let other_ca = root.path().join("other-ca");
    certs(&other_ca, &["--router-name", ROUTER_IP]);
    chown_for_image(&certs_dir);
    chown_for_image(&other_ca);
    let _turn = exam_turn();
    // What the exams in containers are compared with, before the clinic competes for the CPU.
    let reference = SimulatedReference::run(root.path());

    let clinic = Clinic {
        compose: compose_program(),
        project: format!("aorta-it-{pid}"),
        image: format!("aorta-it:{pid}"),
        env: vec![
            ("AORTA_IMAGE".into(), format!("aorta-it:{pid}")),
            ("AORTA_CERTS".into(), certs_dir.display().to_string()),
            ("AORTA_HTTP_PORT".into(), http_port.to_string()),
        ],
        intruder: format!("aorta-it-{pid}-intruder"),
    };

    // 1. The image, from nothing but this build.
    let built = Command::new(repo().join("deploy/docker/build-image"))
        .args(["--tag", &clinic.image, "--binary", AORTA])
        .output()
        .expect("build-image");
    assert!(built.status.success(), "build-image: {}", String::from_utf8_lossy(&built.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&built.stdout).expect("build-image's JSON");
    println!("image: {summary}");

    // 2. Up: every container healthy, the gateway sees all services.
    let t_up = Instant::now();
    clinic.compose_ok(&["up", "-d"]);
    loop {
        let healthy: Vec<String> = SERVICES.iter().map(|s| clinic.health(s)).collect();
        if healthy.iter().all(|h| h == "healthy") {
            break;
        }
        assert!(
            t_up.elapsed() < Duration::from_secs(90),
            "not all healthy: {SERVICES:?} {healthy:?}\n{}",
            clinic.logs("router")
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    let up_s = t_up.elapsed().as_secs_f64();
    let first = clinic.volume_path("dashboard-data").join("first-operator.txt");
    let text = std::fs::read_to_string(&first)
        .unwrap_or_else(|e| panic!("{}: {e}\n{}", first.display(), clinic.logs("gateway")));
    let password = text.lines().find_map(|l| l.strip_prefix("password: ")).expect("password").to_owned();
    let mut dash = Dashboard::login("127.0.0.1", http_port, "operator", &password);
    while !dash.all_alive() {
        assert!(t_up.elapsed() < Duration::from_secs(90), "not all alive: {}", dash.health());
        std::thread::sleep(Duration::from_millis(200));
    }
    println!(
        "clinic up: all 8 containers healthy after {up_s:.1} s, the gateway sees every service after {:.1} s",
        t_up.elapsed().as_secs_f64()
    );
    let planner_log = || clinic.logs("planner");

    let (id, id2) = rt().block_on(async {
        // The host on the clinic's bridge, as the monitor identity: robot states, statuses, twists.
        let endpoint = format!("quic/{ROUTER_IP}:7447");
        let monitor = Node::start("monitor", &tls_client_config(&certs_dir, "monitor", &endpoint, "clinic", "cell0"), Shutdown::new())
            .await
            .unwrap();
        let states: Log<v1::RobotState> = Arc::default();
        let statuses: Log<v1::ExamStatus> = Arc::default();
        let commands: Log<v1::TwistCommand> = Arc::default();
        let (s, st, c) = (states.clone(), statuses.clone(), commands.clone());
        let _c = monitor.subscribe(Topic::TwistCommand, move |m: v1::TwistCommand| c.lock().unwrap().push(m)).await.unwrap();
        let _s = monitor.subscribe(Topic::RobotState, move |m: v1::RobotState| s.lock().unwrap().push(m)).await.unwrap();
        let _st = monitor.subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| st.lock().unwrap().push(m)).await.unwrap();
        eventually(Duration::from_secs(20), "robot state at the monitor", || last(&states).is_some()).await;

        // 3. A whole exam through the dashboard's API, compared with simulate-exam; its recording.
        let id = tokio::task::block_in_place(|| dash.start_exam("DOCKER-1"));
        let report = tokio::task::block_in_place(|| dash.wait_report(&id, Duration::from_secs(120), &planner_log));
        assert_measured(&report, &planner_log());
        println!("exam 1 in containers: {}", reference.assert_agrees(&report));
        let t_mcap = Instant::now();
        let mcap = loop {
            let (status, bytes) = tokio::task::block_in_place(|| dash.get_bytes(&format!("/api/exams/{id}/recording.mcap")));
            if status == 200 {
                break bytes;
            }
            assert!(t_mcap.elapsed() < Duration::from_secs(40), "no recording of {id}: {status}\n{}", clinic.logs("recorder"));
            tokio::time::sleep(Duration::from_millis(500)).await;
        };
        let mut topics = std::collections::BTreeMap::<String, usize>::new();
        for m in mcap::MessageStream::new(&mcap).expect("an MCAP file") {
            *topics.entry(m.expect("an MCAP message").channel.topic.clone()).or_default() += 1;
        }
        assert!(topics.keys().any(|t| t.ends_with("robot/state")), "{topics:?}");
        assert!(topics.keys().any(|t| t.ends_with("exam/report")), "{topics:?}");
        assert!(topics.keys().any(|t| t.ends_with("perception/aorta")), "{topics:?}");
        println!("recording: {} bytes, {} messages on {} topics", mcap.len(), topics.values().sum::<usize>(), topics.len());

        // 4. Perception's container killed mid-exam: the exam pauses; `docker start`: it finishes.
        let id2 = tokio::task::block_in_place(|| dash.start_exam("DOCKER-2"));
        eventually(Duration::from_secs(60), "exam 2 moving the probe", || {
            last(&statuses).is_some_and(|s| s.exam_id == id2 && in_motion(&s))
        })
        .await;
        let perception = clinic.id("perception");
        ok("docker", &["kill", &perception]);
        eventually(Duration::from_secs(30), "exam 2 paused without perception", || {
            last(&statuses).is_some_and(|s| s.exam_id == id2 && s.state == v1::ExamState::Paused as i32)
        })
        .await;
        ok("docker", &["start", &perception]);
        eventually(Duration::from_secs(60), "exam 2 moving again", || {
            last(&statuses).is_some_and(|s| s.exam_id == id2 && in_motion(&s))
                && last(&states).is_some_and(|s| s.mode == v1::RobotMode::Twist as i32)
        })
        .await;

        // 5. The control PC's containers cut off the network while the probe moves: the robot holds.
        let origin = format!("http://127.0.0.1:{http_port}");
        let mut ws = Ws::open("127.0.0.1", http_port, &dash.session.cookie, &origin).expect("the dashboard's live stream");
        tokio::task::block_in_place(|| {
            ws.send(r#"{"subscribe": ["robot/state"]}"#);
            ws.text_until(Duration::from_secs(5), "subscribed", |v| v.get("subscribed").is_some());
        });
        let network = clinic.network();
        let control: Vec<String> = CONTROL_PC.iter().map(|s| clinic.id(s)).collect();
        let cut_ns = aorta_runtime::now_ns();
        for c in &control {
            ok("docker", &["network", "disconnect", &network, c]);
        }
        let cut_done_ms = (aorta_runtime::now_ns() - cut_ns) as f64 * 1e-6;
        eventually(Duration::from_secs(5), "the robot holding", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Hold as i32)
        })
        .await;
        let (hold, last_twist_ns) = first_hold_after(&states.lock().unwrap(), &commands.lock().unwrap(), cut_ns);
        let hold_ns = hold.header.as_ref().unwrap().stamp_ns;
        let after_twist_ms = (hold_ns - last_twist_ns) as f64 * 1e-6;
        println!(
            "control PC disconnected ({cut_done_ms:.0} ms for three `docker network disconnect`): robot in hold {:.1} ms \
             after the first, {after_twist_ms:.1} ms after the last twist's stamp (watchdog 50 ms)",
            (hold_ns - cut_ns) as f64 * 1e-6
        );
        // The watchdog's 50 ms run from the twist's arrival at the robot; its stamp is the mpc's,
        // two bridge hops (mpc → router → robot containers) earlier: 57 ms measured alone, so
        // allow 20 ms for the way and a loaded machine. Without the watchdog it would be never.
        assert!(after_twist_ms <= 50.0 + 20.0, "held {after_twist_ms} ms after the last twist");
        assert!(hold.faults.iter().any(|f| f.code == "watchdog"), "{:?}", hold.faults);
        let held = tokio::task::block_in_place(|| ws.watchdog_hold(Duration::from_secs(5)));
        println!("dashboard stream: robot {} ({})", held["data"]["mode"], held["data"]["faults"]);
        tokio::time::sleep(Duration::from_secs(2)).await;
        for (c, ip) in control.iter().zip(CONTROL_PC_IPS) {
            ok("docker", &["network", "connect", "--ip", ip, &network, c]);
        }
        let report = tokio::task::block_in_place(|| dash.wait_report(&id2, Duration::from_secs(180), &planner_log));
        assert_measured(&report, &planner_log());
        println!("exam 2 (perception killed, control PC cut off): {}", reference.assert_agrees(&report));
        monitor.close().await;
        (id, id2)
    });

    // 6. Down and up again: the exam history is in the volumes.
    let t_down = Instant::now();
    clinic.compose_ok(&["down", "--timeout", "10"]);
    let down_s = t_down.elapsed().as_secs_f64();
    clinic.compose_ok(&["up", "-d"]);
    let t_again = Instant::now();
    let history = loop {
        let answer = std::panic::catch_unwind(|| {
            let d = Dashboard::login("127.0.0.1", http_port, "operator", &password);
            let (status, list) = d.api("GET", "/api/exams", None);
            (d, status, list)
        });
        if let Ok((d, 200, list)) = answer {
            dash = d;
            break list;
        }
        assert!(
            t_again.elapsed() < Duration::from_secs(60),
            "the gateway did not come back\n{}",
            clinic.logs("gateway")
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let text = history.to_string();
    assert!(text.contains(&id) && text.contains(&id2), "history after down/up: {text}");
    println!(
        "down in {down_s:.1} s; up again: the history lists both exams after {:.1} s",
        t_again.elapsed().as_secs_f64()
    );
    assert!(wait_alive(&dash), "not all alive after up: {}", dash.health());

    // 7. An intruder container with a certificate from another CA: no session. The same command
    // with the clinic's monitor certificate answers (so the CA is what fails it).
    let network = clinic.network();
    let status_as = |certs: &Path, name: &str| {
        let mounts = ["ca.pem", "monitor.pem", "monitor.key"]
            .map(|f| format!("{}:/var/lib/aorta/certs/{f}:ro", certs.join(f).display()));
        let mut args = vec!["run", "--rm", "--name", name, "--network", &network];
        for m in &mounts {
            args.extend(["-v", m.as_str()]);
        }
        args.extend([
            clinic.image.as_str(),
            "status",
            "--config",
            "/etc/aorta/clinic/monitor.toml",
            "--expect",
            "robot",
        ]);
        args.extend(["--set", "zenoh.open_timeout_s=5"]);
        run("docker", &args)
    };
    let intruder = status_as(&other_ca, &clinic.intruder);
    let why = String::from_utf8_lossy(&intruder.stderr);
    assert!(!intruder.status.success(), "the intruder got a session: {}", String::from_utf8_lossy(&intruder.stdout));
    assert!(!String::from_utf8_lossy(&intruder.stdout).contains("robot"), "the intruder saw the robot");
    println!("intruder (another CA): refused: {}", why.lines().last().unwrap_or_default());
    let insider = status_as(&certs_dir, &format!("{}-monitor", clinic.project));
    assert!(insider.status.success(), "the clinic's monitor: {}", String::from_utf8_lossy(&insider.stderr));

    // 8. Nothing left behind.
    clinic.remove();
    let left = clinic.leftovers();
    assert!(left.is_empty(), "left behind: {left:?}");
    println!("removed: no container, network or volume left; whole test {:.0} s", t_test.elapsed().as_secs_f64());
}

fn wait_alive(dash: &Dashboard) -> bool {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(60) {
        if dash.all_alive() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    false
}
