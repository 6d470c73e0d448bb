//! `aorta perception geometry` end to end, on masks rendered by the simulator (whose true section
//! is known) and on empty and corrupt files.
#![allow(clippy::unwrap_used)]

use std::process::Command;

const AORTA: &str = env!("CARGO_BIN_EXE_aorta-it");
const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../services/sim/examples/P017.json");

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
            .args(["sim", "frame", "--patient", EXAMPLE, "--probe", probe, "--force", "8", "--out"])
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
        let true_minor = s["ellipse_minor_mm"].as_f64().unwrap();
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
