//! The clinic deployment across hosts: Linux network namespaces (made here; needs root, as CI
//! has) joined by veth pairs on a bridge, each running its `deploy/clinic/<host>/` profiles
//! unchanged — router host (10.77.0.1), robot PC, vision PC, control PC (planner, mpc,
//! tracker), dashboard host (gateway, recorder) — over mutual TLS (zenoh's QUIC link) with the
//! router's access control, certificates from `aorta certs`. This test's own process is a sixth host
//! (10.77.0.200) holding the `monitor` and `intruder` certificates and a dashboard session.
//!
//! One test, in phases: a full exam through the gateway's API; an unauthorised client's
//! twists never move the robot; the control PC's link cut mid-motion (the robot holds within
//! the watchdog, the dashboard's live stream shows the hold and its fault, the link heals and
//! the exam resumes); perception killed mid-exam (the planner pauses) and restarted (the exam
//! completes); the control PC's cable out past the zenoh lease (the dashboard shows its
//! services down, they come back by themselves, the paused exam resumes and is measured); the
//! planner killed with SIGKILL (the record reads `interrupted`); the router restarted (every
//! service reconnects by itself).
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use aorta_planner::store::ExamStore;
use aorta_proto::{Topic, v1};
use aorta_runtime::{Node, Shutdown};

mod common;
use common::web::{Dashboard, Ws, all_alive, assert_measured};
use common::*;

const ROUTER_IP: &str = "10.77.0.1";
const DASHBOARD_IP: &str = "10.77.0.5";
const OBSERVER_IP: &str = "10.77.0.200";

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip (iproute2)");
    assert!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// The hosts of the clinic, as network namespaces on one bridge; removed when dropped.
struct Clinic {
    tag: String,
    namespaces: Vec<String>,
}

impl Clinic {
    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.tag)
    }

    fn build(hosts: &[(&str, &str)]) -> Clinic {
        let tag = format!("aorta{}", std::process::id());
        let mut clinic = Clinic { tag: tag.clone(), namespaces: Vec::new() };
        let lan = clinic.ns("lan");
        ip(&["netns", "add", &lan]);
        clinic.namespaces.push(lan.clone());
        ip(&["-n", &lan, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &lan, "link", "set", "br0", "up"]);
        for (i, (host, addr)) in hosts.iter().enumerate() {
            let ns = clinic.ns(host);
            ip(&["netns", "add", &ns]);
            clinic.namespaces.push(ns.clone());
            let port = format!("p{i}");
            ip(&["link", "add", "eth0", "netns", &ns, "type", "veth", "peer", "name", &port, "netns", &lan]);
            ip(&["-n", &lan, "link", "set", &port, "master", "br0", "up"]);
            ip(&["-n", &ns, "addr", "add", &format!("{addr}/24"), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            apply_sysctl(&ns);
        }
        // This process's host: a veth from the root namespace into the bridge.
        let (here, there) = (format!("{tag}o"), "pobs".to_owned());
        ip(&["link", "add", &here, "type", "veth", "peer", "name", &there, "netns", &lan]);
        ip(&["-n", &lan, "link", "set", &there, "master", "br0", "up"]);
        ip(&["addr", "add", &format!("{OBSERVER_IP}/24"), "dev", &here]);
        ip(&["link", "set", &here, "up"]);
        clinic
    }

    /// Cuts (or heals) `host`'s only link.
    fn link(&self, host: &str, up: bool) {
        ip(&["-n", &self.ns(host), "link", "set", "eth0", if up { "up" } else { "down" }]);
    }
}

impl Drop for Clinic {
    fn drop(&mut self) {
        // Deleting a namespace deletes its veth ends, and with them their peers.
        for ns in self.namespaces.iter().rev() {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// `deploy/sysctl/90-aorta.conf`, as every clinic PC has it, applied inside namespace `ns`.
fn apply_sysctl(ns: &str) {
    let repo = repo();
    let conf = repo.join("deploy/sysctl/90-aorta.conf");
    let out = Command::new("ip").args(["netns", "exec", ns, "sysctl", "-p"]).arg(&conf).output().expect("sysctl");
    assert!(out.status.success(), "sysctl -p {}: {}", conf.display(), String::from_utf8_lossy(&out.stderr));
}

/// A host's working directory (its /var/lib/aorta): `certs/` with the CA and its identities.
fn host_dir(root: &Path, certs: &Path, host: &str, identities: &[&str]) -> PathBuf {
    let dir = root.join(host);
    std::fs::create_dir_all(dir.join("certs")).unwrap();
    std::fs::copy(certs.join("ca.pem"), dir.join("certs/ca.pem")).unwrap();
    for id in identities {
        for ext in ["pem", "key"] {
            std::fs::copy(certs.join(format!("{id}.{ext}")), dir.join(format!("certs/{id}.{ext}"))).unwrap();
        }
    }
    dir
}

fn profile(host: &str, service: &str) -> String {
    let repo = repo();
    repo.join(format!("deploy/clinic/{host}/{service}.toml")).display().to_string()
}

/// `aorta <service> --config deploy/clinic/<host>/<service>.toml` in `host`'s namespace and
/// working directory.
fn start(clinic: &Clinic, host: &str, dir: &Path, service: &str) -> Proc {
    let ns = clinic.ns(host);
    let config = profile(host, service);
    let args = ["netns", "exec", &ns, AORTA, service, "--config", &config];
    Proc::spawn_in("ip", &args, dir, service)
}

#[test]
fn the_clinic_deployment_runs_exams_and_survives_link_cuts_and_crashes() {
    assert!(
        rustix::process::geteuid().is_root(),
        "this test makes network namespaces and needs root (CI runs as root): run it as root"
    );
    let root = tempfile::tempdir().unwrap();
    let certs_dir = root.path().join("ca");
    certs(&certs_dir, &["--router-name", ROUTER_IP]);
    certs(&certs_dir, &["--identity", "intruder"]);
    let hosts = [
        ("router-host", ROUTER_IP),
        ("robot-pc", "10.77.0.2"),
        ("vision-pc", "10.77.0.3"),
        ("control-pc", "10.77.0.4"),
        ("dashboard-host", DASHBOARD_IP),
    ];
    let _turn = exam_turn();
    // What the exams over the clinic's network are compared with, computed before the clinic
    // starts so it does not compete with the services for the CPU.
    let reference = SimulatedReference::run(root.path());
    let clinic = Clinic::build(&hosts);
    let d = |host: &str, ids: &[&str]| host_dir(root.path(), &certs_dir, host, ids);
    let router_dir = d("router-host", &["router"]);
    let robot_dir = d("robot-pc", &["robot"]);
    let vision_dir = d("vision-pc", &["perception"]);
    let control_dir = d("control-pc", &["planner", "mpc", "tracker"]);
    let dash_dir = d("dashboard-host", &["gateway", "recorder"]);
    let planner_log = || tail(&control_dir.join("planner.log"), 80);

    let mut router = start(&clinic, "router-host", &router_dir, "router");
    let _robot = start(&clinic, "robot-pc", &robot_dir, "robot");
    let mut perception = start(&clinic, "vision-pc", &vision_dir, "perception");
    let mut planner = start(&clinic, "control-pc", &control_dir, "planner");
    let _mpc = start(&clinic, "control-pc", &control_dir, "mpc");
    let _tracker = start(&clinic, "control-pc", &control_dir, "tracker");
    let gateway = start(&clinic, "dashboard-host", &dash_dir, "gateway");
    let _recorder = start(&clinic, "dashboard-host", &dash_dir, "recorder");

    // The dashboard: the first operator's password is written by the gateway on first start.
    let first = dash_dir.join("data/first-operator.txt");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !first.exists() {
        assert!(Instant::now() < deadline, "no first operator: {}", gateway.log_text());
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(200));
    let text = std::fs::read_to_string(&first).unwrap();
    let password = text.lines().find_map(|l| l.strip_prefix("password: ")).expect("password").to_owned();
    let dash = Dashboard::login(DASHBOARD_IP, 8080, "operator", &password);
    let t0 = Instant::now();
    while !dash.all_alive() {
        assert!(t0.elapsed() < Duration::from_secs(90), "not all alive: {}\n{}", dash.health(), router.log_text());
        std::thread::sleep(Duration::from_millis(200));
    }
    println!("all 7 services alive on 5 hosts after {:.1} s", t0.elapsed().as_secs_f64());
    let endpoint = format!("quic/{ROUTER_IP}:7447");
    let as_identity = |id: &str| tls_client_config(&certs_dir, id, &endpoint, "clinic", "cell0");

    rt().block_on(async {
        let monitor = Node::start("monitor", &as_identity("monitor"), Shutdown::new()).await.unwrap();
        let states: Log<v1::RobotState> = Arc::default();
        let statuses: Log<v1::ExamStatus> = Arc::default();
        let commands: Log<v1::TwistCommand> = Arc::default();
        let (s, st, c) = (states.clone(), statuses.clone(), commands.clone());
        let _c = monitor
            .subscribe(Topic::TwistCommand, move |m: v1::TwistCommand| c.lock().unwrap().push(m))
            .await
            .unwrap();
        let _s =
            monitor.subscribe(Topic::RobotState, move |m: v1::RobotState| s.lock().unwrap().push(m)).await.unwrap();
        let _st =
            monitor.subscribe(Topic::ExamStatus, move |m: v1::ExamStatus| st.lock().unwrap().push(m)).await.unwrap();
        eventually(Duration::from_secs(20), "robot state at the monitor", || last(&states).is_some()).await;

        // 1. An unauthorised client (a valid certificate, not the mpc's): the robot never moves.
        let intruder = Node::start("intruder", &as_identity("intruder"), Shutdown::new()).await.unwrap();
        let twists = intruder.publisher::<v1::TwistCommand>(Topic::TwistCommand).await.unwrap();
        let before = states.lock().unwrap().len();
        for seq in 1..=50 {
            twists.put(&twist(0.5, seq)).await.unwrap();
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        // (The mpc keeps commanding zero velocity: the robot is in twist mode, standing still.)
        let during = states.lock().unwrap()[before..].to_vec();
        assert!(during.len() > 20, "{} states", during.len());
        let x = |s: &v1::RobotState| s.ee_pose.as_ref().and_then(|p| p.position).map_or(f64::NAN, |p| p.x);
        let moved = during.iter().map(|s| (x(s) - x(&during[0])).abs()).fold(0.0, f64::max);
        assert!(moved < 1e-4, "the intruder's twists moved the probe {moved} m");
        intruder.close().await;

        // 2. A full exam, commanded through the dashboard's API.
        let id = tokio::task::block_in_place(|| dash.start_exam("CLINIC-1"));
        let report = tokio::task::block_in_place(|| dash.wait_report(&id, Duration::from_secs(120), &planner_log));
        assert_measured(&report, &planner_log());
        println!("exam 1 across hosts: {}", reference.assert_agrees(&report));
        // The planner takes raw frames only while refining and measuring: the record has one.
        assert_eq!(report["best_frame"], true, "{report}");
        let mcap = dash_dir.join(format!("data/recordings/{id}.mcap"));
        eventually(Duration::from_secs(40), "the recording on the dashboard host", || mcap.is_file()).await;

        // 3. The control PC's link cut while the probe moves: the robot holds by itself.
        let id2 = tokio::task::block_in_place(|| dash.start_exam("CLINIC-2"));
        eventually(Duration::from_secs(60), "exam 2 moving the probe", || {
            last(&statuses).is_some_and(|s| s.exam_id == id2 && in_motion(&s))
                && last(&states).is_some_and(|s| s.mode == v1::RobotMode::Twist as i32)
        })
        .await;
        let origin = format!("http://{DASHBOARD_IP}:8080");
        let mut ws = Ws::open(DASHBOARD_IP, 8080, &dash.session.cookie, &origin).expect("the dashboard's live stream");
        tokio::task::block_in_place(|| {
            ws.send(r#"{"subscribe": ["robot/state"]}"#);
            ws.text_until(Duration::from_secs(5), "subscribed", |v| v.get("subscribed").is_some());
        });
        let cut_ns = aorta_runtime::now_ns();
        clinic.link("control-pc", false);
        eventually(Duration::from_secs(2), "the robot holding", || {
            last(&states).is_some_and(|s| s.mode == v1::RobotMode::Hold as i32)
        })
        .await;
        let (hold, last_twist_ns) = first_hold_after(&states.lock().unwrap(), &commands.lock().unwrap(), cut_ns);
        let hold_ns = hold.header.as_ref().unwrap().stamp_ns;
        let hold_ms = (hold_ns - cut_ns) as f64 * 1e-6;
        let after_twist_ms = (hold_ns - last_twist_ns) as f64 * 1e-6;
        println!(
            "link cut → robot state in hold after {hold_ms:.1} ms, {after_twist_ms:.1} ms after the last twist's stamp (watchdog 50 ms)"
        );
        // The watchdog's 50 ms run from the twist's arrival; allow 10 ms for its way there.
        assert!(after_twist_ms <= 50.0 + 10.0, "held {after_twist_ms} ms after the last twist");
        // (From `cut_ns` it reads longer by however long `ip link set down`, another process,
        // takes to cut: 0–20 ms here. What the robot guarantees is counted from the last twist.)
        assert!(hold.faults.iter().any(|f| f.code == "watchdog"), "{:?}", hold.faults);
        // The dashboard shows it: the robot's hold and its watchdog fault on the live stream.
        let held = tokio::task::block_in_place(|| ws.watchdog_hold(Duration::from_secs(5)));
        println!("dashboard stream: robot {} ({})", held["data"]["mode"], held["data"]["faults"]);
        // Healed within the zenoh lease (10 s): the sessions survive and the exam goes on (a
        // longer cut follows in phase 5).
        tokio::time::sleep(Duration::from_secs(2)).await;
        clinic.link("control-pc", true);
        eventually(Duration::from_secs(60), "exam 2 moving again", || {
            last(&statuses)
                .is_some_and(|s| s.exam_id == id2 && (in_motion(&s) || s.state == v1::ExamState::Measuring as i32))
        })
        .await;

        // 4. Perception killed mid-exam: the planner pauses; restarted: the exam completes.
        perception.signal(rustix::process::Signal::KILL);
        perception.wait_exit(Duration::from_secs(5)).expect("perception killed");
        eventually(Duration::from_secs(30), "exam 2 paused without perception", || {
            last(&statuses).is_some_and(|s| s.exam_id == id2 && s.state == v1::ExamState::Paused as i32)
        })
        .await;
        perception = start(&clinic, "vision-pc", &vision_dir, "perception");
        let report =
            tokio::task::block_in_place(|| dash.wait_report(&id2, Duration::from_secs(180), &planner_log));
        assert_measured(&report, &planner_log());
        println!("exam 2 (link cut + perception restart): {}", reference.assert_agrees(&report));

        // 5. The control PC's cable out for longer than the zenoh lease (10 s): the dashboard
        // shows its services down, they reconnect by themselves once it is back, and the paused
        // exam resumes where it was and is measured.
        let id_long = tokio::task::block_in_place(|| dash.start_exam("CLINIC-5"));
        eventually(Duration::from_secs(60), "the exam moving the probe", || {
            last(&statuses).is_some_and(|s| s.exam_id == id_long && in_motion(&s))
        })
        .await;
        let control_pc = ["planner", "mpc", "tracker"];
        let cut = Instant::now();
        clinic.link("control-pc", false);
        loop {
            let h = tokio::task::block_in_place(|| dash.health());
            if control_pc.iter().all(|s| h["services"][*s] == false) {
                break;
            }
            assert!(cut.elapsed() < Duration::from_secs(30), "the control PC still shown alive: {h}");
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        let shown_down_s = cut.elapsed().as_secs_f64();
        tokio::time::sleep(Duration::from_secs(14).saturating_sub(cut.elapsed())).await;
        clinic.link("control-pc", true);
        let healed = Instant::now();
        while !tokio::task::block_in_place(|| dash.all_alive()) {
            assert!(healed.elapsed() < Duration::from_secs(30), "the control PC did not come back");
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        let back_s = healed.elapsed().as_secs_f64();
        let report =
            tokio::task::block_in_place(|| dash.wait_report(&id_long, Duration::from_secs(180), &planner_log));
        assert_measured(&report, &planner_log());
        println!(
            "14 s cut: control PC shown down after {shown_down_s:.1} s, back {back_s:.1} s after the heal; exam: {}",
            reference.assert_agrees(&report)
        );

        // 6. The planner killed with SIGKILL mid-exam: the record survives and reads interrupted.
        let id3 = tokio::task::block_in_place(|| dash.start_exam("CLINIC-3"));
        eventually(Duration::from_secs(60), "exam 3 running", || {
            last(&statuses).is_some_and(|s| s.exam_id == id3 && in_motion(&s))
        })
        .await;
        planner.signal(rustix::process::Signal::KILL);
        planner.wait_exit(Duration::from_secs(5)).expect("planner killed");
        let db = control_dir.join("data/exams.sqlite");
        assert_eq!(ExamStore::open(&db).unwrap().get(&id3).unwrap().state, "running");
        planner = start(&clinic, "control-pc", &control_dir, "planner");
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let rec = ExamStore::open(&db).unwrap().get(&id3).unwrap();
            if rec.state != "running" {
                assert_eq!(rec.state, "interrupted", "{rec:?}");
                break;
            }
            assert!(Instant::now() < deadline, "still running: {}", planner.log_text());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }

        // 7. The router restarted: every service reconnects by itself.
        router.signal(rustix::process::Signal::KILL);
        router.wait_exit(Duration::from_secs(5)).expect("router killed");
        let gone = states.lock().unwrap().len();
        tokio::time::sleep(Duration::from_millis(500)).await;
        router = start(&clinic, "router-host", &router_dir, "router");
        let t_router = Instant::now();
        loop {
            let h = tokio::task::block_in_place(|| dash.health());
            if all_alive(&h) && states.lock().unwrap().len() > gone + 10 {
                break;
            }
            assert!(t_router.elapsed() < Duration::from_secs(60), "not reconnected: {h}\n{}", router.log_text());
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
        println!("every service back {:.1} s after the router restarted", t_router.elapsed().as_secs_f64());
        // And exams run again.
        let id4 = tokio::task::block_in_place(|| dash.start_exam("CLINIC-4"));
        assert_ne!(id4, id3);
        monitor.close().await;
    });
    drop(perception);
    drop(planner);
    drop(router);
}
