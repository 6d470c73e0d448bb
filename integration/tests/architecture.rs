//! The layering of `docs/ARCHITECTURE.md`, checked on the sources: which workspace crates each
//! crate may depend on, and no import loop between the files of any crate.

#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every crate of the workspace: its folder and the workspace crates its library may use
/// (`[dependencies]`; tests and tools may use more).
const LAYERS: &[(&str, &[&str])] = &[
    // Protocol.
    ("proto", &[]),
    // Runtime.
    ("services/runtime", &["aorta-proto"]),
    // Pure domain crates with their service module; the simulator is the data source of the
    // robot's sim driver and of perception's training.
    ("services/sim", &["aorta-proto", "aorta-runtime"]),
    ("services/robot", &["aorta-proto", "aorta-runtime", "aorta-sim"]),
    ("services/perception", &["aorta-proto", "aorta-runtime", "aorta-sim"]),
    // The MPC monitors the robot's whole body: the robot's kinematics, body geometry and SSM.
    ("services/mpc", &["aorta-proto", "aorta-runtime", "aorta-robot"]),
    ("services/planner", &["aorta-proto", "aorta-runtime"]),
    ("services/tracker", &["aorta-proto", "aorta-runtime"]),
    // The gateway sends each exam's DICOM objects to the PACS and reads its worklist.
    ("services/gateway", &["aorta-proto", "aorta-runtime", "aorta-dicom"]),
    ("services/recorder", &["aorta-proto", "aorta-runtime"]),
    ("services/router", &["aorta-proto", "aorta-runtime"]),
    ("services/shim", &["aorta-proto", "aorta-runtime"]),
    // The DICOM objects of an exam: from the exam's values (the protocol's calendar only).
    ("services/dicom", &["aorta-proto"]),
    // VEGAN learns from image + mask pairs; perception's pictures (and, for its evaluation,
    // its segmentation network); the simulator's seeded generator.
    ("services/vegan", &["aorta-sim", "aorta-perception"]),
    // The in-process simulation composes the domain crates.
    (
        "services/harness",
        &["aorta-proto", "aorta-runtime", "aorta-sim", "aorta-robot", "aorta-perception", "aorta-mpc", "aorta-planner"],
    ),
];

/// The workspace crates named in the `[dependencies]` table of a manifest.
fn workspace_dependencies(manifest: &str) -> BTreeSet<String> {
    let mut in_dependencies = false;
    let mut found = BTreeSet::new();
    for line in manifest.lines().map(str::trim) {
        if line.starts_with('[') {
            in_dependencies = line == "[dependencies]";
        } else if in_dependencies && line.starts_with("aorta-") {
            let name = line.split(['.', ' ', '=']).next().unwrap_or_default();
            found.insert(name.to_owned());
        }
    }
    found
}

#[test]
fn every_crate_uses_only_the_layers_below_it() {
    let members: Vec<&str> = LAYERS.iter().map(|(dir, _)| *dir).collect();
    let root = std::fs::read_to_string(repo().join("Cargo.toml")).unwrap();
    for dir in root.lines().filter_map(|l| l.trim().strip_prefix('"')?.strip_suffix("\",")) {
        let tool = matches!(dir, "services/cli" | "integration");
        assert!(
            tool || members.contains(&dir),
            "{dir} is a workspace member missing from LAYERS here and in docs/ARCHITECTURE.md"
        );
    }
    let mut violations = Vec::new();
    for (dir, allowed) in LAYERS {
        let manifest = std::fs::read_to_string(repo().join(dir).join("Cargo.toml")).unwrap();
        for dep in workspace_dependencies(&manifest) {
            if !allowed.contains(&dep.as_str()) {
                violations.push(format!("{dir} depends on {dep}"));
            }
        }
    }
    assert!(violations.is_empty(), "layering broken:\n{}", violations.join("\n"));
    let planner = std::fs::read_to_string(repo().join("services/planner/Cargo.toml")).unwrap();
    let deps = workspace_dependencies(&planner);
    for other in ["aorta-robot", "aorta-perception", "aorta-mpc", "aorta-sim"] {
        assert!(!deps.contains(other), "the planner library must not depend on {other}");
    }
}

/// The modules of a crate (one per file below `src/`; `lib` is the crate root) and the modules
/// each one refers to: through `crate::module`, `crate::Item` (an item of the root, or one it
/// re-exports: an edge to `lib`), and from the root through `module::` paths and re-exports.
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut files = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    let name = |path: &Path| {
        let rel = path.strip_prefix(src).unwrap().with_extension("");
        let rel = rel.to_string_lossy().replace('\\', "/");
        rel.strip_suffix("/mod").unwrap_or(&rel).split('/').next().unwrap_or_default().to_owned()
    };
    let modules: BTreeSet<String> = files.iter().map(|f| name(f)).filter(|m| m != "main").collect();
    let mut graph: BTreeMap<String, BTreeSet<String>> = modules.iter().map(|m| (m.clone(), BTreeSet::new())).collect();
    // Modules written inline in the root (`pub mod v1 { … }`) are their own leaves.
    let root = std::fs::read_to_string(src.join("lib.rs")).unwrap_or_default();
    let inline: BTreeSet<String> = root
        .lines()
        .filter_map(|l| l.trim().trim_start_matches("pub ").strip_prefix("mod ")?.strip_suffix(" {").map(str::to_owned))
        .collect();
    for f in &files {
        let from = name(f);
        if !modules.contains(&from) {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        // Unit tests may reach anywhere in their crate.
        let code = text.split("#[cfg(test)]\nmod tests").next().unwrap_or_default();
        // Doc links are not imports.
        let code: String = code.lines().filter(|l| !l.trim_start().starts_with("//")).flat_map(|l| [l, "\n"]).collect();
        let mut refs: Vec<String> = Vec::new();
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            if let Some(group) = rest.strip_prefix('{') {
                let group = group.split('}').next().unwrap_or_default();
                refs.extend(group.split(',').map(|p| p.trim().split("::").next().unwrap_or_default().to_owned()));
            } else {
                refs.push(
                    rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).next().unwrap_or_default().to_owned(),
                );
            }
        }
        if from == "lib" {
            // The root's own paths into its modules (`pub mod` declares, it does not import).
            for line in code.lines().filter(|l| !l.contains("mod ")) {
                refs.extend(modules.iter().filter(|m| line.contains(&format!("{m}::"))).cloned());
            }
        }
        for to in refs {
            if inline.contains(&to) {
                continue;
            }
            let to = if modules.contains(&to) || to.is_empty() { to } else { "lib".to_owned() };
            if to != from && modules.contains(&to) {
                graph.get_mut(&from).unwrap().insert(to);
            }
        }
    }
    graph
}

/// One import loop of `graph`, if any, as the modules along it.
fn find_loop(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|p| p == m) {
            let mut cycle = path[at..].to_vec();
            cycle.push(m.to_owned());
            return Some(cycle);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_owned());
        for next in &graph[m] {
            if let Some(c) = visit(next, graph, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_owned());
        None
    }
    let mut done = BTreeSet::new();
    graph.keys().find_map(|m| visit(m, graph, &mut Vec::new(), &mut done))
}

#[test]
fn no_crate_has_an_import_loop_between_its_files() {
    let mut loops = Vec::new();
    let crates = LAYERS.iter().map(|(dir, _)| *dir).chain(["services/cli", "integration"]);
    for dir in crates {
        let src = repo().join(dir).join("src");
        if let Some(cycle) = find_loop(&module_graph(&src)) {
            loops.push(format!("{dir}: {}", cycle.join(" → ")));
        }
    }
    assert!(loops.is_empty(), "import loops:\n{}", loops.join("\n"));
}

#[test]
fn the_loop_finder_finds_loops() {
    let graph = |edges: &[(&str, &str)]| {
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in edges {
            g.entry((*a).into()).or_default().insert((*b).into());
            g.entry((*b).into()).or_default();
        }
        g
    };
    assert_eq!(find_loop(&graph(&[("a", "b"), ("b", "c")])), None);
    let cycle = find_loop(&graph(&[("a", "b"), ("b", "c"), ("c", "a")])).unwrap();
    assert_eq!(cycle.first(), cycle.last());
    assert_eq!(cycle.len(), 4);
    let manifest = "[dependencies]\naorta-proto.workspace = true\nserde = \"1\"\n\n[dev-dependencies]\naorta-sim.workspace = true\n";
    assert_eq!(workspace_dependencies(manifest), BTreeSet::from(["aorta-proto".to_owned()]));
}
