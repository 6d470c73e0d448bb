//! Forward kinematics of third-party URDFs as they are published, checked against pybullet (an
//! independent URDF reader and kinematics, pinned in `integration/robot/requirements.txt`,
//! installed by `integration/run-tests` in `${AORTA_PY_CACHE:-$HOME/.cache/aorta}/pybullet-venv`):
//! pybullet's own `kuka_iiwa/model.urdf` and `franka_panda/panda.urdf` (whose fixed joints carry
//! `<axis xyz="0 0 0"/>`, as Franka's description writes them), 20 seeded random configurations
//! each, every link frame of `aorta robot geometry` within 1e-6 m and 1e-6 rad of pybullet's.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;

mod common;
use common::*;

fn python() -> PathBuf {
    let cache = std::env::var_os("AORTA_PY_CACHE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(std::env::var_os("HOME").unwrap()).join(".cache/aorta"));
    let path = cache.join("pybullet-venv/bin/python");
    assert!(path.is_file(), "{}: no pybullet venv (integration/run-tests installs it)", path.display());
    path
}

/// The data file of pybullet's `pybullet_data` package.
fn pybullet_data(model: &str) -> PathBuf {
    let o = Command::new(python())
        .args(["-c", "import pybullet_data; print(pybullet_data.getDataPath())"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    PathBuf::from(String::from_utf8(o.stdout).unwrap().trim()).join(model)
}

/// A small deterministic generator (seeded; no dependency).
struct Lcg(u64);

impl Lcg {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}

fn compare(model: &str, tip: &str, seed: u64) -> (f64, f64) {
    let urdf = pybullet_data(model);
    let chain = aorta_robot::kinematics::Chain::from_urdf_file(&urdf, tip).unwrap_or_else(|e| panic!("{model}: {e}"));
    let names: Vec<String> = chain.joint_names().iter().map(|s| (*s).to_owned()).collect();
    let limits = chain.limits().to_vec();
    let mut rng = Lcg(seed);
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    for _ in 0..20 {
        let q: Vec<f64> = limits.iter().map(|(lo, hi)| rng.uniform(lo.max(-2.8), hi.min(2.8))).collect();
        let values: serde_json::Map<String, Value> =
            names.iter().cloned().zip(q.iter().map(|v| Value::from(*v))).collect();
        let theirs = Command::new(python())
            .arg(repo().join("integration/robot/pybullet_fk.py"))
            .arg(&urdf)
            .arg(Value::Object(values).to_string())
            .output()
            .unwrap();
        assert!(theirs.status.success(), "pybullet: {}", String::from_utf8_lossy(&theirs.stderr));
        let theirs: Value = serde_json::from_slice(&theirs.stdout).unwrap();
        let q_arg = q.iter().map(|v| format!("{v:.17}")).collect::<Vec<_>>().join(",");
        let ours = Command::new(AORTA)
            .args(["robot", "geometry", "--urdf"])
            .arg(&urdf)
            .args(["--tip", tip, "--q", &q_arg])
            .output()
            .unwrap();
        assert!(ours.status.success(), "aorta robot geometry: {}", String::from_utf8_lossy(&ours.stderr));
        let ours: Value = serde_json::from_slice(&ours.stdout).unwrap();
        let mut compared = 0;
        for link in ours["links"].as_array().unwrap().iter().skip(1) {
            let name = link["link"].as_str().unwrap();
            let t = theirs[name].as_array().unwrap_or_else(|| panic!("{model}: pybullet has no link {name}"));
            let t: Vec<f64> = t.iter().map(|v| v.as_f64().unwrap()).collect();
            let p: Vec<f64> = link["position"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            let r: Vec<f64> = link["quaternion"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            let dp = ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2) + (p[2] - t[2]).powi(2)).sqrt();
            // The angle between the orientations from the chord between the unit quaternions,
            // θ = 4·asin(‖q₁ ∓ q₂‖/2) (well conditioned at small angles, unlike acos of the dot
            // product; pybullet's are single precision: normalised first).
            let n = (t[3] * t[3] + t[4] * t[4] + t[5] * t[5] + t[6] * t[6]).sqrt();
            let chord = |sign: f64| (0..4).map(|k| (r[k] - sign * t[3 + k] / n).powi(2)).sum::<f64>().sqrt();
            let angle = 4.0 * (chord(1.0).min(chord(-1.0)) / 2.0).min(1.0).asin();
            worst_m = worst_m.max(dp);
            worst_rad = worst_rad.max(angle);
            assert!(dp < 1e-6 && angle < 1e-6, "{model} {name} at q = {q:?}: {dp:e} m, {angle:e} rad apart");
            compared += 1;
        }
        assert!(compared >= names.len(), "{model}: {compared} links compared");
    }
    (worst_m, worst_rad)
}

#[test]
fn forward_kinematics_of_published_urdfs_agrees_with_pybullet() {
    for (model, tip, seed) in
        [("kuka_iiwa/model.urdf", "lbr_iiwa_link_7", 11), ("franka_panda/panda.urdf", "panda_hand", 12)]
    {
        let (m, rad) = compare(model, tip, seed);
        println!("{model} → {tip}: 20 configurations, worst link frame {m:.2e} m, {rad:.2e} rad from pybullet");
    }
}
