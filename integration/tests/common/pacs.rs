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
pub struct Netns {
    /// Its name (`ip netns`).
    pub name: String,
    /// Whether dropping this deletes it.
    owned: bool,
}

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
        Netns { name, owned: true }
    }

    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.name, program]);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        if self.owned {
            let _ = Command::new("ip").args(["netns", "delete", &self.name]).output();
        }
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
    let args = ["netns", "exec", &ns.name, "Orthanc", "orthanc.json"];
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
    /// there), with a handle on it that does not delete it; a panic in `f` is this caller's.
    pub fn run<T: Send + 'static>(&self, f: impl FnOnce(&Netns) -> T + Send + 'static) -> T {
        let path = format!("/var/run/netns/{}", self.name);
        let handle = Netns { name: self.name.clone(), owned: false };
        let handle = std::thread::spawn(move || {
            let ns = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
            rustix::thread::move_into_link_name_space(
                std::os::fd::AsFd::as_fd(&ns),
                Some(rustix::thread::LinkNameSpaceType::Network),
            )
            .expect("setns into the test's network namespace");
            f(&handle)
        });
        handle.join().unwrap_or_else(|e| std::panic::resume_unwind(e))
    }
}

/// A worklist of two scheduled procedures for today — the ultrasound screening of DOE^JANE
/// (MRN-4711, accession ACC-0001, station AORTA) and a CT — written by pydicom
/// (`integration/dicom/worklist.py`) into `dir`; returns the Orthanc configuration that serves
/// it (the Modality Worklists plugin; our AE a known modality, as Orthanc answers worklist
/// queries only from those; UTF-8 answers).
pub fn scheduled_worklist(dir: &Path) -> Value {
    std::fs::create_dir_all(dir).unwrap();
    let today = aorta_proto::calendar::utc_from_unix_ns(aorta_runtime::now_ns()).0;
    let today = format!("{:04}{:02}{:02}", today.year, today.month, today.day);
    let item = |name: &str,
                id: &str,
                sex: &str,
                born: &str,
                acc: &str,
                what: &str,
                station: &str,
                modality: &str,
                at: &str| {
        serde_json::json!({
            "patient_name": name, "patient_id": id, "issuer_of_patient_id": "CLINIC", "birth_date": born, "sex": sex,
            "accession_number": acc, "requested_procedure_id": format!("RP-{acc}"), "requested_procedure_description": what,
            "study_instance_uid": "", "scheduled_station_ae_title": station, "scheduled_start_date": today,
            "scheduled_start_time": at, "modality": modality, "scheduled_procedure_step_id": format!("SPS-{acc}"),
            "scheduled_procedure_step_description": what,
        })
    };
    let items = serde_json::json!([
        item("DOE^JANE", "MRN-4711", "F", "19560312", "ACC-0001", "AAA screening", "AORTA", "US", "090000"),
        item("ROE^RICHARD", "MRN-0815", "M", "19500101", "ACC-0002", "CT abdomen", "CT1", "CT", "100000"),
    ]);
    let o = Command::new(python())
        .arg(repo().join("integration/dicom/worklist.py"))
        .arg(dir)
        .arg(items.to_string())
        .output()
        .unwrap();
    assert!(o.status.success(), "worklist.py: {}", String::from_utf8_lossy(&o.stderr));
    serde_json::json!({
        "Plugins": ["/usr/share/orthanc/plugins/libModalityWorklists.so"],
        "Worklists": { "Enable": true, "Database": dir },
        "DicomModalities": { "aorta": ["AORTA", "127.0.0.1", 104] },
        "DefaultEncoding": "Utf8",
    })
}

/// `aorta up` flags for the gateway's PACS on the namespace's Orthanc, with the worklist, and
/// `extra` keys of `[service.pacs]`.
pub fn gateway_pacs_settings(extra: &[&str]) -> Vec<String> {
    let address = format!("address=\"127.0.0.1:{DICOM_PORT}\"");
    let keys = ["enabled=true", address.as_str(), "worklist=true", "institution=\"aorta test clinic\""];
    keys.iter().chain(extra).flat_map(|kv| ["--set".to_owned(), format!("gateway.service.pacs.{kv}")]).collect()
}
