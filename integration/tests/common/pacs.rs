//! A real PACS for the DICOM tests: Debian's Orthanc in a network namespace the test makes
//! (loopback only), its REST API read with a small Python helper, dicom3tools' `dciodvfy`, and
//! the pinned pydicom venv `integration/run-tests` installs.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

use super::{Proc, repo};

/// The pydicom venv's Python.
pub fn python() -> PathBuf {
    let cache = std::env::var_os("AORTA_PY_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap()).join(".cache/aorta"));
    let path = cache.join("dicom-venv/bin/python");
    assert!(path.is_file(), "{}: no pydicom venv (integration/run-tests installs it)", path.display());
    path
}

/// dciodvfy's findings for one file: (errors, warnings).
pub fn dciodvfy(path: &Path) -> (Vec<String>, Vec<String>) {
    let out = Command::new("dciodvfy")
        .arg(path)
        .output()
        .unwrap_or_else(|e| panic!("dciodvfy (Debian dicom3tools; integration/run-tests installs it): {e}"));
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let pick = |prefix: &str| text.lines().filter(|l| l.starts_with(prefix)).map(str::to_owned).collect::<Vec<_>>();
    (pick("Error"), pick("Warning"))
}

/// A network namespace with only loopback, removed when dropped.
pub struct Netns(pub String);

impl Netns {
    pub fn new() -> Netns {
        static MADE: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let name = format!("aorta-pacs-{}-{n}", std::process::id());
        let ip = |args: &[&str]| {
            let o = Command::new("ip").args(args).output().expect("ip");
            assert!(o.status.success(), "ip {args:?}: {}", String::from_utf8_lossy(&o.stderr));
        };
        ip(&["netns", "add", &name]);
        ip(&["-n", &name, "link", "set", "lo", "up"]);
        Netns(name)
    }

    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.0, program]);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.0]).output();
    }
}

pub const DICOM_PORT: &str = "4242";
pub const HTTP_PORT: &str = "8042";

/// Orthanc in `ns` with its storage in `dir`, `extra` merged into its configuration.
pub fn orthanc(ns: &Netns, dir: &Path, extra: &Value) -> Proc {
    std::fs::create_dir_all(dir.join("storage")).unwrap();
    let mut config = serde_json::json!({
        "Name": "aorta-it",
        "StorageDirectory": dir.join("storage"),
        "IndexDirectory": dir.join("storage"),
        "DicomAet": "ORTHANC",
        "DicomPort": DICOM_PORT.parse::<u16>().unwrap(),
        "HttpPort": HTTP_PORT.parse::<u16>().unwrap(),
        "RemoteAccessAllowed": false,
        "AuthenticationEnabled": false,
        "DicomCheckCalledAet": true,
        "Plugins": [],
    });
    for (k, v) in extra.as_object().unwrap() {
        config[k] = v.clone();
    }
    std::fs::write(dir.join("orthanc.json"), config.to_string()).unwrap();
    let args = ["netns", "exec", &ns.0, "Orthanc", "orthanc.json"];
    let p = Proc::spawn_in("ip", &args, dir, "orthanc");
    let t0 = Instant::now();
    while rest(ns, "/system").is_err() {
        assert!(t0.elapsed() < Duration::from_secs(30), "Orthanc did not start:\n{}", p.log_text());
        std::thread::sleep(Duration::from_millis(200));
    }
    p
}

pub fn rest(ns: &Netns, path: &str) -> Result<Value, String> {
    let o = ns
        .command(python().to_str().unwrap())
        .arg(repo().join("integration/dicom/orthanc.py"))
        .args([HTTP_PORT, path])
        .output()
        .unwrap();
    if o.status.success() {
        Ok(serde_json::from_slice(&o.stdout).unwrap())
    } else {
        Err(String::from_utf8_lossy(&o.stderr).into_owned())
    }
}

impl Netns {
    /// Runs `f` on a thread inside the namespace (its sockets and the processes it starts are
    /// there); a panic in `f` is this caller's.
    pub fn run<T: Send + 'static>(&self, f: impl FnOnce() -> T + Send + 'static) -> T {
        let path = format!("/var/run/netns/{}", self.0);
        let handle = std::thread::spawn(move || {
            let ns = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            rustix::thread::move_into_link_name_space(
                std::os::fd::AsFd::as_fd(&ns),
                Some(rustix::thread::LinkNameSpaceType::Network),
            )
            .expect("setns into the test's network namespace");
            f()
        });
        handle.join().unwrap_or_else(|e| std::panic::resume_unwind(e))
    }
}
