//! `aorta sim cohort|frame|upgrade|gallery`: virtual patients and simulated B-mode frames.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use aorta_sim::image::{Canvas, save_png_gray};
use aorta_sim::{Patient, ProbePose, ScannerSettings, Simulator, cohort};

#[derive(clap::Subcommand)]
pub enum SimCommand {
    /// The simulated patient and ultrasound machine for an external robot (the C shim, UDP):
    /// renders `us/frame` at the probe pose it publishes on `robot/state`.
    Scanner(aorta_runtime::NodeArgs),
    /// Write N seeded virtual patients (aorta.patient.v2), cohort.csv (one row per patient) and
    /// cohort_stats.json (the cohort's statistics, also printed).
    Cohort {
        /// Cohort seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Number of patients.
        #[arg(long, default_value_t = 20)]
        n: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Render one frame (PNG) with its aorta mask, its label image (label value × 10) and true
    /// section (JSON).
    Frame {
        /// Patient file (aorta.patient.v2, or v1 upgraded on load).
        #[arg(long)]
        patient: PathBuf,
        /// Probe face centre and orientation: x,y,z (mm, patient frame), rx,ry,rz (degrees).
        #[arg(long, allow_hyphen_values = true)]
        probe: String,
        /// Contact force, N.
        #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
        force: f64,
        /// Time, s (breathing and pulse phase).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        time: f64,
        /// Scanner settings (JSON; keys of ScannerSettings).
        #[arg(long)]
        settings: Option<PathBuf>,
        /// Output PNG; `.mask.png`, `.labels.png` and `.json` are written beside it.
        #[arg(long)]
        out: PathBuf,
    },
    /// Upgrade a patient file to aorta.patient.v2 (a v1 file gets the documented defaults; a v2
    /// file is validated and rewritten). Writes to stdout unless `-o` or `--in-place` is given.
    Upgrade {
        /// Patient file (aorta.patient.v1 or v2).
        input: PathBuf,
        /// Output file.
        #[arg(short, long, conflicts_with = "in_place")]
        out: Option<PathBuf>,
        /// Overwrite the input file.
        #[arg(long)]
        in_place: bool,
    },
    /// Render the labelled contact sheet of typical cases.
    Gallery {
        /// Output directory (gallery.png).
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(cmd: SimCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        SimCommand::Cohort { seed, n, out } => cohort_cmd(seed, n, &out),
        SimCommand::Frame { patient, probe, force, time, settings, out } => {
            frame_cmd(&patient, &probe, force, time, settings.as_deref(), &out)
        }
        SimCommand::Gallery { out } => gallery_cmd(&out),
        SimCommand::Upgrade { input, out, in_place } => {
            upgrade_cmd(&input, if in_place { Some(input.as_path()) } else { out.as_deref() })
        }
        SimCommand::Scanner(args) => crate::services::run_scanner(&args),
    }
}

fn cohort_cmd(seed: u64, n: usize, out: &Path) -> anyhow::Result<ExitCode> {
    if n == 0 || n > 100_000 {
        bail!("--n must be between 1 and 100000");
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let members = cohort::generate(seed, n);
    for (i, m) in members.iter().enumerate() {
        m.patient.save(&out.join(format!("{}.json", m.patient.id)))?;
        if (i + 1) % 50 == 0 || i + 1 == n {
            eprint!("\rwrote {}/{n} patients", i + 1);
        }
    }
    eprintln!();
    let csv = out.join("cohort.csv");
    std::fs::write(&csv, cohort::summary_csv(&members)).with_context(|| format!("cannot write {}", csv.display()))?;
    let stats = cohort::CohortStats::of(seed, &members);
    let stats_path = out.join(cohort::STATS_FILE);
    std::fs::write(&stats_path, serde_json::to_string_pretty(&stats)? + "\n")
        .with_context(|| format!("cannot write {}", stats_path.display()))?;
    print!("{}", stats.table());
    println!("{n} patients, cohort.csv and cohort_stats.json in {}", out.display());
    Ok(ExitCode::SUCCESS)
}

fn upgrade_cmd(input: &Path, out: Option<&Path>) -> anyhow::Result<ExitCode> {
    let patient = Patient::load(input)?;
    let text = patient.to_json()?;
    match out {
        Some(path) => {
            std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))?;
            eprintln!("{} → {} ({})", input.display(), path.display(), aorta_sim::patient::SCHEMA);
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("frame");
    out.with_file_name(format!("{stem}{suffix}"))
}

fn frame_cmd(
    patient: &Path,
    probe: &str,
    force: f64,
    time: f64,
    settings: Option<&Path>,
    out: &Path,
) -> anyhow::Result<ExitCode> {
    if !(force.is_finite() && (0.0..=150.0).contains(&force)) {
        bail!("--force must be within [0, 150] N, got {force}");
    }
    if !time.is_finite() || time < 0.0 {
        bail!("--time must be a non-negative number of seconds, got {time}");
    }
    let json_path = sibling(out, ".json");
    let mask_path = sibling(out, ".mask.png");
    let labels_path = sibling(out, ".labels.png");
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    };
    if same(&json_path, patient) || same(out, patient) || same(&mask_path, patient) || same(&labels_path, patient) {
        bail!("--out {} would overwrite the patient file {}; choose another name", out.display(), patient.display());
    }
    let patient = Patient::load(patient)?;
    let pose = ProbePose::parse(probe)?;
    let settings = match settings {
        Some(p) => ScannerSettings::load(p)?,
        None => ScannerSettings::default(),
    };
    let mut sim = Simulator::new(settings)?;
    let frame = sim.render_patient(&patient, &pose, force, time, &aorta_sim::TissueState::default());
    let section = sim.section(&patient, &pose, force, time);
    save_png_gray(out, frame.width, frame.height, &frame.pixels)?;
    save_png_gray(&mask_path, frame.width, frame.height, &frame.aorta_mask())?;
    // Label values spread over the grey range (value × 10) so each class is told apart.
    let labels: Vec<u8> = frame.labels.iter().map(|l| l.saturating_mul(10)).collect();
    save_png_gray(&labels_path, frame.width, frame.height, &labels)?;
    let json = serde_json::json!({
        "patient": patient.id,
        "width": frame.width,
        "height": frame.height,
        "mm_per_px": frame.mm_per_px,
        "origin_px": [frame.origin_px.0, frame.origin_px.1],
        "force_n": force,
        "time_s": time,
        "section": section,
        "aorta_echo": {
            "lines_crossing": frame.aorta_echo.lines_crossing,
            "lines_above_noise": frame.aorta_echo.lines_above_noise,
            "visible": frame.aorta_echo.visible(),
        },
    });
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    println!("{} {} {} {}", out.display(), mask_path.display(), labels_path.display(), json_path.display());
    Ok(ExitCode::SUCCESS)
}

fn gallery_cmd(out: &Path) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let members = cohort::generate(2026, 400);
    let pick = |f: &dyn Fn(&Patient) -> bool| members.iter().map(|m| &m.patient).find(|p| f(p)).cloned();
    let normal = pick(&|p| p.max_diameter() < 23.0 && !p.has_gas() && p.bmi < 28.0).context("no normal patient")?;
    let aneurysm = members
        .iter()
        .map(|m| &m.patient)
        .filter(|p| !p.has_gas())
        .max_by(|a, b| a.max_diameter().total_cmp(&b.max_diameter()))
        .cloned()
        .context("no aneurysm")?;
    let obese =
        members.iter().map(|m| &m.patient).max_by(|a, b| a.bmi.total_cmp(&b.bmi)).cloned().context("no high BMI")?;
    let mut gas = normal.clone();
    gas.id = "GAS".into();
    let c = gas.aorta_center(0.0);
    gas.bowel = vec![aorta_sim::patient::BowelLoop {
        center_mm: [c[0] - 12.0, 0.0, -(gas.layers().wall_mm() + 12.0)],
        radius_mm: 9.0,
        length_mm: 0.0,
        direction_deg: 0.0,
        wall_mm: 2.0,
        content: aorta_sim::patient::BowelContent::Gas,
    }];
    let at = |p: &Patient| {
        let c = p.aorta_center(0.0);
        [c[0], 0.0]
    };
    let peak_y = |p: &Patient| {
        let (i, _) =
            p.aorta.diameter_mm.iter().enumerate().fold((0, 0.0), |b, (i, d)| if *d > b.1 { (i, *d) } else { b });
        p.aorta.centerline_mm[i][1]
    };
    type Case = (String, Patient, [f64; 6], f64, ScannerSettings);
    let s = ScannerSettings::default;
    let [nx, _] = at(&normal);
    let cases: Vec<Case> = vec![
        ("NORMAL".into(), normal.clone(), [nx, 0.0, 0.0, 0.0, 0.0, 0.0], 10.0, s()),
        (
            format!("ANEURYSM {:.0} MM", aneurysm.max_diameter()),
            aneurysm.clone(),
            [aneurysm.aorta_center(peak_y(&aneurysm))[0], peak_y(&aneurysm), 0.0, 0.0, 0.0, 0.0],
            10.0,
            s(),
        ),
        (format!("HIGH BMI {:.0}", obese.bmi), obese.clone(), [at(&obese)[0], 0.0, 0.0, 0.0, 0.0, 0.0], 12.0, s()),
        ("GAS SHADOW".into(), gas.clone(), [nx, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, s()),
        ("OBLIQUE 35 DEG".into(), normal.clone(), [nx, 0.0, 0.0, 0.0, 0.0, 35.0], 10.0, s()),
        ("LIGHT PRESS 3 N".into(), normal.clone(), [nx, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, s()),
        ("HARD PRESS 20 N".into(), normal.clone(), [nx, 0.0, 0.0, 0.0, 0.0, 0.0], 20.0, s()),
        (
            "2 MHZ".into(),
            normal.clone(),
            [nx, 0.0, 0.0, 0.0, 0.0, 0.0],
            10.0,
            ScannerSettings { frequency_mhz: 2.0, ..s() },
        ),
        (
            "6 MHZ".into(),
            normal.clone(),
            [nx, 0.0, 0.0, 0.0, 0.0, 0.0],
            10.0,
            ScannerSettings { frequency_mhz: 6.0, ..s() },
        ),
    ];
    let (tile, label_h, cols) = (400usize, 28usize, 3usize);
    // The fan is wider than deep: keep only the rows it uses.
    let probe_sim = Simulator::new(ScannerSettings { width_px: tile, height_px: tile, ..ScannerSettings::default() })?;
    let fan_rows = ((ScannerSettings::default().depth_mm + 8.0) / probe_sim.mm_per_px()).ceil() as usize;
    let tile_h = fan_rows.min(tile);
    let rows = cases.len().div_ceil(cols);
    let mut sheet = Canvas::new(cols * tile, rows * (tile_h + label_h), 16);
    for (k, (label, patient, probe, force, settings)) in cases.iter().enumerate() {
        let settings = ScannerSettings { width_px: tile, height_px: tile, ..settings.clone() };
        let mut sim = Simulator::new(settings)?;
        let pose = ProbePose::from_xyz_rxyz_deg(*probe)?;
        let frame = sim.render_patient(patient, &pose, *force, 0.0, &aorta_sim::TissueState::default());
        let (x, y) = ((k % cols) * tile, (k / cols) * (tile_h + label_h));
        sheet.text(x + 8, y + 7, 2, 230, label);
        sheet.blit(x, y + label_h, frame.width, tile_h, &frame.pixels[..frame.width * tile_h]);
        eprint!("\rgallery {}/{}", k + 1, cases.len());
    }
    eprintln!();
    let path = out.join("gallery.png");
    sheet.save(&path)?;
    println!("{}", path.display());
    Ok(ExitCode::SUCCESS)
}
