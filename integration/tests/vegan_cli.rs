//! `aorta vegan dataset|train|generate` end to end on frames and masks rendered by `aorta sim
//! frame`: near-duplicates dropped, a short progressive run, generation from the masks, and bad
//! inputs refused by name.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");
mod common;

fn aorta(args: &[&str]) -> Output {
    Command::new(AORTA).args(args).output().unwrap()
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Five poses, the second rendered twice in a row (a near-duplicate), as one sequence.
fn rendered(dir: &Path) {
    let patient = common::repo().join("services/sim/examples/P017.json").display().to_string();
    let poses = ["0,0,0,0,0,0", "4,0,0,0,0,10", "4,0,0,0,0,10", "-6,0,0,0,0,-15", "0,0,0,0,0,30", "8,0,0,0,0,0"];
    let mut frames = Vec::new();
    for (k, probe) in poses.iter().enumerate() {
        let out = dir.join(format!("f{k}.png"));
        let status = Command::new(AORTA)
            .args(["sim", "frame", "--patient", &patient, "--probe", probe, "--force", "8", "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        frames.push(
            serde_json::json!({"image": format!("f{k}.png"), "mask": format!("f{k}.mask.png"), "sequence": "sweep"}),
        );
    }
    let manifest = serde_json::json!({"schema": "aorta.vegan.dataset.v1", "frames": frames});
    std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
}

#[test]
fn a_dataset_trains_a_generator_that_generates_from_masks() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, data, model, generated) =
        (dir.path().join("raw"), dir.path().join("data"), dir.path().join("model"), dir.path().join("gen"));
    std::fs::create_dir(&raw).unwrap();
    rendered(&raw);
    let s = |p: &Path| p.display().to_string();
    let report = json(&aorta(&["vegan", "dataset", "--input", &s(&raw), "--out", &s(&data), "--size", "16"]));
    assert_eq!(report["frames_read"], 6);
    assert_eq!(report["frames_dropped"], 1, "the repeated pose is a near-duplicate: {report}");
    assert_eq!(report["frames_kept"], 5);
    let trained = json(&aorta(&[
        "vegan",
        "train",
        "--data",
        &s(&data),
        "--out",
        &s(&model),
        "--max-res",
        "16",
        "--schedule-scale",
        "0.0001",
        "--batch-size",
        "2",
    ]));
    assert_eq!(trained["finished"], true, "{trained}");
    for f in ["model.json", "generator.bpk", "discriminator.bpk", "history.csv", "losses.png", "samples/step1_8px.png"]
    {
        assert!(model.join(f).is_file(), "{f}");
    }
    // Training again into the same folder is refused; --resume of a finished run does nothing.
    let again = aorta(&["vegan", "train", "--data", &s(&data), "--out", &s(&model), "--max-res", "8"]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    let out = aorta(&[
        "vegan",
        "generate",
        "--model",
        &s(&model),
        "--masks",
        &s(&data),
        "--n",
        "7",
        "--alpha",
        "0.5",
        "--out",
        &s(&generated),
    ]);
    let g = json(&out);
    assert_eq!(g["frames"], 7);
    assert_eq!(g["size"], 16);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(generated.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames"].as_array().unwrap().len(), 7);
    // The metrics: a set against itself, and the synthetic set against the real one.
    let same = json(&aorta(&["vegan", "metrics", "--real", &s(&data), "--synthetic", &s(&data), "--pairs", "20"]));
    assert_eq!(same["js_distance"], 0.0);
    assert!(same["cross_ssim"].as_f64().unwrap() > 0.0);
    let m = json(&aorta(&["vegan", "metrics", "--real", &s(&data), "--synthetic", &s(&generated), "--pairs", "20"]));
    assert!(m["js_distance"].as_f64().unwrap() > 0.0, "{m}");
    assert_eq!(m["mask_fidelity"]["frames"], 7);
    // The generated set is itself a dataset VEGAN reads.
    let reread = json(&aorta(&["vegan", "dataset", "--input", &s(&generated), "--out", &s(&dir.path().join("re"))]));
    assert_eq!(reread["frames_read"], 7);
}

#[test]
fn bad_inputs_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    std::fs::create_dir(&raw).unwrap();
    rendered(&raw);
    std::fs::remove_file(raw.join("f3.mask.png")).unwrap();
    let s = |p: &Path| p.display().to_string();
    let out = aorta(&["vegan", "dataset", "--input", &s(&raw), "--out", &s(&dir.path().join("o"))]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("f3.mask.png"), "{}", String::from_utf8_lossy(&out.stderr));
    for (args, needle) in [
        (vec!["vegan", "dataset", "--input", "/nonexistent", "--out", "/tmp/x", "--size", "100"], "--size"),
        (vec!["vegan", "train", "--data", "/nonexistent", "--out", "/tmp/x", "--max-res", "96"], "--max-res"),
        (vec!["vegan", "train", "--data", "/nonexistent", "--out", "/nonexistent-model", "--resume"], "--resume"),
        (vec!["vegan", "generate", "--model", "/nonexistent", "--masks", "/x", "--out", "/tmp/x"], "--model"),
    ] {
        let out = aorta(&args);
        assert!(!out.status.success(), "{args:?}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(needle),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
