//! `aorta perception geometry` end to end, on masks rendered by the simulator (whose true section
//! is known) and on empty and corrupt files.
#![allow(clippy::unwrap_used)]

use std::process::Command;

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");
mod common;

fn example_patient() -> String {
    common::repo().join("services/sim/examples/P017.json").display().to_string()
}

fn geometry(mask: &std::path::Path) -> (bool, serde_json::Value, String) {
    let out = Command::new(AORTA).args(["perception", "geometry", "--mask"]).arg(mask).output().unwrap();
    let json = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.success(), json, String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn geometry_of_simulated_masks_matches_the_true_section() {
    let dir = tempfile::tempdir().unwrap();
    // Straight on, and rotated 35° about the beam (an elliptic section).
    for (probe, oblique) in [("0,0,0,0,0,0", false), ("0,0,0,0,0,35", true)] {
        let out = dir.path().join("f.png");
        let status = Command::new(AORTA)
            .args(["sim", "frame", "--patient", &example_patient(), "--probe", probe, "--force", "8", "--out"])
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success());
        let truth: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("f.json")).unwrap()).unwrap();
        let s = &truth["section"];
        let mm = truth["mm_per_px"].as_f64().unwrap();
        let (ok, g, err) = geometry(&dir.path().join("f.mask.png"));
        assert!(ok, "{err}");
        let e = &g["ellipse"];
        let minor_mm = e["minor"].as_f64().unwrap() * mm;
        let major_mm = e["major"].as_f64().unwrap() * mm;
        let true_minor = s["minor_diameter_mm"].as_f64().unwrap();
        let true_major = s["ellipse_major_mm"].as_f64().unwrap();
        assert!((minor_mm / true_minor - 1.0).abs() < 0.03, "minor {minor_mm} vs {true_minor} mm");
        assert!((major_mm / true_major - 1.0).abs() < 0.03, "major {major_mm} vs {true_major} mm");
        if oblique {
            assert!(major_mm / minor_mm > 1.1, "the oblique section is elliptic: {major_mm}/{minor_mm}");
        }
        let c = &s["center_px"];
        assert!((e["cx"].as_f64().unwrap() - c[0].as_f64().unwrap()).abs() < 1.0);
        assert!((e["cy"].as_f64().unwrap() - c[1].as_f64().unwrap()).abs() < 1.0);
        let r_mm = g["mec"]["r"].as_f64().unwrap() * mm;
        assert!(r_mm * 2.0 >= true_major * 0.97, "the circle encloses the section: {r_mm}");
    }
}

#[test]
fn empty_and_corrupt_masks() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.png");
    aorta_sim::image::save_png_gray(&empty, 32, 32, &[0; 32 * 32]).unwrap();
    let (ok, g, _) = geometry(&empty);
    assert!(ok);
    assert!(g["mec"].is_null() && g["ellipse"].is_null());
    assert_eq!(g["area_px"], 0);
    let bad = dir.path().join("bad.png");
    std::fs::write(&bad, b"\x89PNG\r\n\x1a\ntruncated").unwrap();
    let (ok, _, err) = geometry(&bad);
    assert!(!ok && err.contains("not a readable PNG") && err.contains("bad.png"), "{err}");
}

#[test]
fn dataset_renders_frames_and_masks_split_by_patient() {
    let dir = tempfile::tempdir().unwrap();
    let (cohort, data) = (dir.path().join("cohort"), dir.path().join("data"));
    let ok =
        Command::new(AORTA).args(["sim", "cohort", "--seed", "5", "--n", "6", "--out"]).arg(&cohort).output().unwrap();
    assert!(ok.status.success());
    let out = Command::new(AORTA)
        .args(["perception", "dataset", "--frames-per-patient", "12", "--size", "128", "--cohort"])
        .arg(&cohort)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("72/72 frames (100 %)"), "progress shown");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        summary["frames"]["train"].as_u64().unwrap()
            + summary["frames"]["val"].as_u64().unwrap()
            + summary["frames"]["test"].as_u64().unwrap(),
        72
    );
    let manifest = std::fs::read_to_string(data.join("manifest.csv")).unwrap();
    let rows: Vec<Vec<&str>> = manifest.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 72);
    // Every patient in exactly one split.
    let mut split_of = std::collections::HashMap::new();
    for r in &rows {
        assert_eq!(*split_of.entry(r[1]).or_insert(r[0]), r[0], "patient {} in two splits", r[1]);
    }
    assert!(split_of.values().any(|s| *s == "test") && split_of.values().any(|s| *s == "train"));
    // Images and masks exist, at the requested size; lifted frames have empty masks.
    for r in rows.iter().take(12) {
        let (w, h, img) = aorta_sim::image::load_png_gray(&data.join(r[2])).unwrap();
        let (_, _, mask) = aorta_sim::image::load_png_gray(&data.join(r[3])).unwrap();
        assert_eq!((w, h, img.len(), mask.len()), (128, 128, 128 * 128, 128 * 128));
        assert_eq!(r[5] == "1", mask.iter().any(|&m| m > 0));
        if r[4] == "lifted" {
            assert_eq!(r[5], "0");
        }
    }
    assert!(rows.iter().any(|r| r[5] == "0"), "some frames show no aorta");
    // A second run into the same directory is refused.
    let again = Command::new(AORTA)
        .args(["perception", "dataset", "--cohort"])
        .arg(&cohort)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("not empty"));
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(AORTA).args(args).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

/// Train → eval → infer through the command line: a one-epoch run on a tiny 64×64 dataset
/// writes a complete model directory that eval and infer accept; the shipped model, evaluated
/// on freshly simulated held-out patients, segments well.
#[test]
fn train_eval_and_infer_commands() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let (ok, _, err) = run(&["sim", "cohort", "--seed", "11", "--n", "7", "--out", &p("cohort")]);
    assert!(ok, "{err}");
    let (ok, _, err) = run(&[
        "perception",
        "dataset",
        "--cohort",
        &p("cohort"),
        "--frames-per-patient",
        "6",
        "--size",
        "64",
        "--out",
        &p("small"),
    ]);
    assert!(ok, "{err}");
    let (ok, out, err) = run(&["perception", "train", "--data", &p("small"), "--out", &p("model"), "--epochs", "1"]);
    assert!(ok, "{err}");
    assert!(err.contains("epoch   1/1"), "progress: {err}");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["best_epoch"], 1);
    for f in ["weights.bpk", "model.json", "history.csv", "training_curve.png", "checkpoints/epoch_001.bpk"] {
        assert!(dir.path().join("model").join(f).is_file(), "{f} missing");
    }
    let history = std::fs::read_to_string(dir.path().join("model/history.csv")).unwrap();
    assert_eq!(history.lines().count(), 2, "{history}");
    // Refuses to overwrite a model, names bad arguments.
    let (ok, _, err) = run(&["perception", "train", "--data", &p("small"), "--out", &p("model")]);
    assert!(!ok && err.contains("not empty"), "{err}");
    let (ok, _, err) = run(&["perception", "train", "--data", &p("small"), "--out", &p("m2"), "--arch", "huge"]);
    assert!(!ok && err.contains("--arch"), "{err}");
    let (ok, _, err) = run(&["perception", "eval", "--data", &p("small"), "--model", &p("model"), "--split", "nope"]);
    assert!(!ok && err.contains("--split"), "{err}");
    let (ok, _, err) = run(&["perception", "eval", "--data", &p("small"), "--model", &p("cohort")]);
    assert!(!ok && err.contains("model.json"), "{err}");

    let (ok, out, err) = run(&["perception", "eval", "--data", &p("small"), "--model", &p("model"), "--split", "val"]);
    assert!(ok, "{err}");
    let e: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["dice", "iou", "n", "false_detection_rate", "by_condition"] {
        assert!(!e[k].is_null(), "{k} missing in {e}");
    }
    assert!(e["hardest_tenth"].is_null(), "the validation split cannot rank itself: {e}");
    let (ok, out, err) = run(&["perception", "eval", "--data", &p("small"), "--model", &p("model"), "--split", "test"]);
    assert!(ok && err.contains("val frames to rank the hardest tenth"), "{err}");
    let e: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(!e["dice"].is_null(), "{e}");

    // A set marked evaluation-only (as the independent PyMUST phantoms are) is refused by
    // training, naming the mark; evaluation still reads it.
    let manifest = dir.path().join("small/manifest.csv");
    let marked: String = std::fs::read_to_string(&manifest)
        .unwrap()
        .lines()
        .enumerate()
        .map(|(i, l)| format!("{l},{}\n", if i == 0 { "purpose" } else { "evaluation-only" }))
        .collect();
    std::fs::write(&manifest, marked).unwrap();
    let (ok, _, err) = run(&["perception", "train", "--data", &p("small"), "--out", &p("m3"), "--epochs", "1"]);
    assert!(!ok && err.contains("evaluation-only") && err.contains("training"), "{err}");
    assert!(!dir.path().join("m3/weights.bpk").exists());
    let (ok, out, err) = run(&["perception", "eval", "--data", &p("small"), "--model", &p("model"), "--split", "val"]);
    assert!(ok, "{err}");
    let e: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(e["detection_rate"].is_number() && e["look_alikes"].is_object(), "{e}");

    // The shipped model on 256×256 frames of patients it never saw.
    let (ok, _, err) = run(&[
        "perception",
        "dataset",
        "--cohort",
        &p("cohort"),
        "--frames-per-patient",
        "8",
        "--seed",
        "99",
        "--out",
        &p("full"),
    ]);
    assert!(ok, "{err}");
    let shipped = common::repo().join("services/perception/models/aorta-unet").display().to_string();
    let (ok, out, err) = run(&["perception", "eval", "--data", &p("full"), "--model", &shipped, "--split", "train"]);
    assert!(ok, "{err}");
    let e: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(e["n"].as_u64().unwrap() >= 15, "{e}");
    // The shipped model scores Dice 0.59 on its held-out v2 test patients (its README); a broken
    // or untrained model scores near 0 on these randomised-scanner frames.
    assert!(e["dice"].as_f64().unwrap() > 0.35 && e["iou"].as_f64().unwrap() > 0.25, "{e}");

    // Infer one frame: JSON AortaMeasurement, the mask and the preview.
    let manifest = std::fs::read_to_string(dir.path().join("full/manifest.csv")).unwrap();
    let row: Vec<&str> = manifest.lines().skip(1).find(|l| l.contains(",on,1,")).unwrap().split(',').collect();
    let (frame, truth_mm, mm_per_px) = (dir.path().join("full").join(row[2]), row[6], row[16]);
    let (ok, out, err) = run(&[
        "perception",
        "infer",
        "--image",
        &frame.display().to_string(),
        "--model",
        &shipped,
        "--mm-per-px",
        mm_per_px,
        "--out",
        &p("mask.png"),
        "--preview",
        &p("preview.jpg"),
    ]);
    assert!(ok, "{err}");
    let m: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(m["detected"], true, "{m}");
    let truth: f64 = truth_mm.parse().unwrap();
    assert!((m["minor_diameter_mm"].as_f64().unwrap() - truth).abs() < 3.0, "{m} vs {truth}");
    for k in ["center_px", "offset_mm", "mec_diameter_mm", "confidence", "latency_ms"] {
        assert!(!m[k].is_null(), "{k} missing in {m}");
    }
    let (g_ok, g, _) = geometry(&dir.path().join("mask.png"));
    assert!(g_ok && g["area_px"].as_u64().unwrap() > 50, "{g}");
    assert_eq!(&std::fs::read(dir.path().join("preview.jpg")).unwrap()[..2], &[0xFF, 0xD8]);
    let (ok, _, err) = run(&["perception", "infer", "--image", &p("cohort"), "--model", &shipped]);
    assert!(!ok && err.contains("--image"), "{err}");
}

/// Reads a little-endian float32 .npy file (the format `aorta perception forward` writes).
fn read_npy_f32(path: &std::path::Path) -> (String, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00", "magic and version 1.0");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + len) % 64, 0, "header padded to 64 bytes");
    let header = String::from_utf8(bytes[10..10 + len].to_vec()).unwrap();
    let data = bytes[10 + len..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    (header, data)
}

/// `aorta perception export --onnx` writes the shipped model as ONNX and says what it holds;
/// `forward` writes the network's input and logits as .npy and times it; bad paths are named.
#[test]
fn export_onnx_and_forward_commands() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let (ok, out, err) = run(&["perception", "export", "--onnx", &p("unet.onnx")]);
    assert!(ok, "{err}");
    let e: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(e["inputs"][0]["name"], "frame");
    assert_eq!(e["inputs"][0]["shape"], serde_json::json!([1, 1, 256, 256]));
    assert_eq!(e["outputs"][0]["name"], "logits");
    assert_eq!(e["opset"], 13);
    let size = std::fs::metadata(dir.path().join("unet.onnx")).unwrap().len();
    assert_eq!(e["bytes"].as_u64(), Some(size));
    // ≈ 488 k float32 parameters, so ≈ 2 MB.
    assert!(e["parameters"].as_u64().unwrap() > 400_000 && size > 4 * 400_000, "{e}");
    assert!(e["nodes"].as_u64().unwrap() > 30, "{e}");
    // The same model from its directory gives the same file.
    let shipped = common::repo().join("services/perception/models/aorta-unet").display().to_string();
    let (ok, _, err) = run(&["perception", "export", "--onnx", &p("dir.onnx"), "--model", &shipped]);
    assert!(ok, "{err}");
    assert_eq!(std::fs::read(p("unet.onnx")).unwrap(), std::fs::read(p("dir.onnx")).unwrap());

    // Errors: a directory that does not exist, a directory as the file, a model directory
    // without a model.
    let missing = dir.path().join("no/such/dir/unet.onnx").display().to_string();
    let (ok, _, err) = run(&["perception", "export", "--onnx", &missing]);
    assert!(!ok && err.contains("--onnx") && err.contains("no/such/dir"), "{err}");
    let (ok, _, err) = run(&["perception", "export", "--onnx", &p("")]);
    assert!(!ok && err.contains("is a directory"), "{err}");
    let (ok, _, err) = run(&["perception", "export", "--onnx", &p("x.onnx"), "--model", &p("no-model")]);
    assert!(!ok && err.contains("--model") && err.contains("model.json"), "{err}");
    assert!(!dir.path().join("x.onnx").exists(), "nothing written on error");

    // forward: the input is the frame in [0, 1], the logits are a map with both signs.
    let frame = dir.path().join("f.png");
    let status = Command::new(AORTA)
        .args(["sim", "frame", "--patient", &example_patient(), "--probe", "0,0,0,0,0,0", "--force", "8", "--out"])
        .arg(&frame)
        .status()
        .unwrap();
    assert!(status.success());
    let (ok, out, err) = run(&[
        "perception",
        "forward",
        "--image",
        &frame.display().to_string(),
        "--input-npy",
        &p("x.npy"),
        "--logits-npy",
        &p("z.npy"),
        "--iterations",
        "3",
        "--warmup",
        "1",
    ]);
    assert!(ok, "{err}");
    let f: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(f["iterations"], 3);
    assert!(f["median_ms"].as_f64().unwrap() > 0.0, "{f}");
    let (header, x) = read_npy_f32(&dir.path().join("x.npy"));
    assert!(header.contains("'descr': '<f4'") && header.contains("'shape': (1, 1, 256, 256,)"), "{header}");
    assert_eq!(x.len(), 256 * 256);
    assert!(x.iter().all(|v| (0.0..=1.0).contains(v)) && x.iter().any(|&v| v > 0.1));
    let (_, z) = read_npy_f32(&dir.path().join("z.npy"));
    assert_eq!(z.len(), 256 * 256);
    assert!(z.iter().any(|&v| v > 0.0) && z.iter().any(|&v| v < 0.0), "the aorta and its surroundings");
    let (ok, _, err) = run(&["perception", "forward", "--image", &p("none.png")]);
    assert!(!ok && err.contains("--image"), "{err}");
}
