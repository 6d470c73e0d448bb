//! `aorta dicom export`: an exam's DICOM objects (ultrasound image of the best frame, cine of the
//! measurement, Enhanced SR; `aorta_dicom`) written to a folder, readable by any DICOM tool.
//!
//! Offline from an `aorta simulate-exam` report: `REPORT.json`, its best frame `REPORT.png` and
//! the measurement's frames `REPORT.cine/` (written beside it by simulate-exam).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use aorta_dicom::{Cine, Device, ExamDocument, Findings, Patient, RgbImage, UidScheme};
use serde_json::Value;

/// `aorta dicom …`.
#[derive(clap::Subcommand)]
pub enum DicomCommand {
    /// Write one exam's DICOM objects (US image, US multi-frame cine, Enhanced SR) to a folder.
    Export(ExportArgs),
    /// Send DICOM files (or every `.dcm` of a folder) to a PACS with C-STORE; one line per object.
    Send(SendArgs),
}

#[derive(clap::Args)]
pub struct SendArgs {
    /// The PACS's storage SCP, `host:port`.
    #[arg(long)]
    to: String,
    /// The PACS's AE title.
    #[arg(long, default_value = "ORTHANC")]
    called_ae: String,
    /// Our AE title.
    #[arg(long, default_value = "AORTA")]
    calling_ae: String,
    /// Connection, read and write timeout, s.
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Files, or folders whose `.dcm` files are sent.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// An `aorta simulate-exam` report (JSON); its `.png` and `.cine/` beside it are used when present.
    #[arg(long)]
    report: PathBuf,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// UID root: `2.25` (UUID-derived UIDs) or the site's registered root (≤ 30 characters).
    #[arg(long, default_value = "2.25")]
    uid_root: String,
    /// Institution Name in every object.
    #[arg(long)]
    institution: Option<String>,
    /// The robot cell's serial number (Device Serial Number, the SR's device observer).
    #[arg(long, default_value = "sim-cell0")]
    device_serial: String,
    /// When the exam took place, ns since the Unix epoch (default: the report file's
    /// modification time; a simulated exam has no wall-clock time of its own).
    #[arg(long)]
    started_ns: Option<u64>,
}

pub fn run(cmd: DicomCommand) -> anyhow::Result<std::process::ExitCode> {
    match cmd {
        DicomCommand::Export(a) => export(a),
        DicomCommand::Send(a) => send(a),
    }
}

fn send(a: SendArgs) -> anyhow::Result<std::process::ExitCode> {
    if !(a.timeout_s.is_finite() && a.timeout_s > 0.0) {
        bail!("--timeout-s {} is not a positive number of seconds", a.timeout_s);
    }
    for (name, ae) in [("--called-ae", &a.called_ae), ("--calling-ae", &a.calling_ae)] {
        if ae.trim().is_empty() || ae.len() > 16 || !ae.is_ascii() || ae.contains('\\') {
            bail!("{name} {ae:?}: an AE title is 1 to 16 ASCII characters without a backslash");
        }
    }
    let mut files = Vec::new();
    for p in &a.paths {
        if p.is_dir() {
            let mut in_dir: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| p.display().to_string())?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "dcm"))
                .collect();
            in_dir.sort();
            files.extend(in_dir);
        } else {
            files.push(p.clone());
        }
    }
    let objects = files.iter().map(|f| dicom_object_open(f)).collect::<anyhow::Result<Vec<_>>>()?;
    let pacs = aorta_dicom::store::Pacs {
        address: a.to.clone(),
        called_ae_title: a.called_ae.clone(),
        calling_ae_title: a.calling_ae.clone(),
        timeout: std::time::Duration::from_secs_f64(a.timeout_s),
    };
    let refs: Vec<_> = objects.iter().collect();
    let statuses = aorta_dicom::store::store(&pacs, &refs)?;
    let mut failed = 0;
    for (file, s) in files.iter().zip(&statuses) {
        let what = if s.stored() { "stored" } else { "NOT STORED" };
        failed += usize::from(!s.stored());
        let comment = s.comment.as_deref().map(|c| format!(": {c}")).unwrap_or_default();
        println!(
            "{}  {}  {what} (status 0x{:04X}, {}{comment})",
            file.display(),
            s.sop_instance_uid,
            s.status,
            s.meaning()
        );
    }
    Ok(if failed == 0 { std::process::ExitCode::SUCCESS } else { std::process::ExitCode::FAILURE })
}

fn dicom_object_open(path: &Path) -> anyhow::Result<aorta_dicom::DicomFile> {
    aorta_dicom::open_file(path).with_context(|| format!("{}: not a DICOM file", path.display()))
}

/// Cine metadata, `REPORT.cine/cine.json` (written by simulate-exam).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CineIndex {
    /// Time between frames, ms.
    pub frame_time_ms: f64,
    /// Pixel spacing, mm.
    pub mm_per_px: f64,
    /// The frames' PNG files in order, relative to the folder.
    pub frames: Vec<String>,
}

fn export(a: ExportArgs) -> anyhow::Result<std::process::ExitCode> {
    let uids = UidScheme::new(&a.uid_root).context("--uid-root")?;
    let text = std::fs::read_to_string(&a.report).with_context(|| format!("--report {}", a.report.display()))?;
    let report: Value =
        serde_json::from_str(&text).with_context(|| format!("--report {}: not JSON", a.report.display()))?;
    let started_ns = match a.started_ns {
        Some(ns) => ns,
        None => {
            let modified = std::fs::metadata(&a.report).and_then(|m| m.modified())?;
            modified.duration_since(std::time::UNIX_EPOCH)?.as_nanos() as u64
        }
    };
    let doc = document(&report, &a, started_ns)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    let objects = aorta_dicom::exam_objects(&doc, &uids)?;
    for o in &objects {
        let path = a.out.join(o.kind.file_name());
        o.object.write_to_file(&path).with_context(|| format!("writing {}", path.display()))?;
        println!("{}  {}  {}", path.display(), o.sop_class_uid, o.sop_instance_uid);
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn field<'a>(report: &'a Value, key: &str, path: &Path) -> anyhow::Result<&'a Value> {
    report.get(key).filter(|v| !v.is_null()).with_context(|| format!("{}: no {key:?}", path.display()))
}

fn number(report: &Value, key: &str, path: &Path) -> anyhow::Result<f64> {
    field(report, key, path)?.as_f64().with_context(|| format!("{}: {key:?} is not a number", path.display()))
}

fn string(report: &Value, key: &str, path: &Path) -> anyhow::Result<String> {
    let v = field(report, key, path)?;
    v.as_str().map(str::to_owned).with_context(|| format!("{}: {key:?} is not a string", path.display()))
}

/// The exam document of a simulate-exam report and the files beside it.
fn document(report: &Value, a: &ExportArgs, started_ns: u64) -> anyhow::Result<ExamDocument> {
    let path = a.report.as_path();
    if report.get("exam_id").is_some() && report.get("seed").is_none() {
        bail!(
            "{}: a live exam's report; export it with the planner's record (--exam on a running system is not \
             implemented yet) — this command reads `aorta simulate-exam` reports",
            path.display()
        );
    }
    let patient_id = string(report, "patient_id", path)?;
    let seed = field(report, "seed", path)?
        .as_u64()
        .with_context(|| format!("{}: \"seed\" is not a count", path.display()))?;
    if report.get("minor_diameter_mm").is_none_or(Value::is_null) {
        bail!("{}: the exam measured nothing ({}): no DICOM objects to write", path.display(), report["failure"]);
    }
    let findings = Findings {
        mec_diameter_mm: number(report, "mec_diameter_mm", path)?,
        minor_diameter_mm: number(report, "minor_diameter_mm", path)?,
        classification: string(report, "classification", path)?,
        recommendation: string(report, "recommendation", path)?,
    };
    let png = a.report.with_extension("png");
    let best_frame = if png.is_file() {
        let mm_per_px = number(report, "best_frame_mm_per_px", path)?;
        Some(read_rgb(&png, mm_per_px)?)
    } else {
        None
    };
    let cine_dir = a.report.with_extension("cine");
    let cine = if cine_dir.is_dir() { Some(read_cine(&cine_dir)?) } else { None };
    let key = format!("sim:{patient_id}:{seed}");
    Ok(ExamDocument {
        study_id: format!("SIM-{seed}"),
        exam_key: key,
        started_ns,
        patient: Patient { id: patient_id, ..Patient::default() },
        device: Device {
            manufacturer: "aorta project".into(),
            model: "aorta robotic ultrasound screening (simulated cell)".into(),
            serial_number: a.device_serial.clone(),
            software_version: format!("aorta {}", env!("CARGO_PKG_VERSION")),
            institution: a.institution.clone(),
        },
        findings,
        best_frame,
        cine,
    })
}

/// The best frame with its overlay: an 8-bit RGB PNG.
fn read_rgb(path: &Path, mm_per_px: f64) -> anyhow::Result<RgbImage> {
    let file = std::fs::File::open(path).with_context(|| path.display().to_string())?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info().with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut rgb = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut rgb).with_context(|| format!("{}: not a PNG", path.display()))?;
    if info.color_type != png::ColorType::Rgb {
        bail!("{}: {:?} PNG, want 8-bit RGB (the best frame with its overlay)", path.display(), info.color_type);
    }
    rgb.truncate(info.buffer_size());
    Ok(RgbImage { width: info.width, height: info.height, mm_per_px, rgb })
}

fn read_cine(dir: &Path) -> anyhow::Result<Cine> {
    let index_path = dir.join("cine.json");
    let text = std::fs::read_to_string(&index_path).with_context(|| index_path.display().to_string())?;
    let index: CineIndex = serde_json::from_str(&text).with_context(|| index_path.display().to_string())?;
    let mut frames = Vec::with_capacity(index.frames.len());
    let mut size = None;
    for name in &index.frames {
        let path = dir.join(name);
        let (width, height, pixels) = aorta_sim::image::load_png_gray(&path)?;
        if *size.get_or_insert((width, height)) != (width, height) {
            bail!("{}: {width} × {height} px, unlike the cine's first frame", path.display());
        }
        frames.push(pixels);
    }
    let (width, height) = size.with_context(|| format!("{}: no frames", index_path.display()))?;
    Ok(Cine {
        width: width as u32,
        height: height as u32,
        mm_per_px: index.mm_per_px,
        frame_time_ms: index.frame_time_ms,
        frames,
    })
}

/// Writes the measurement's frames as `dir/frame-NNN.png` (8-bit grayscale) and `dir/cine.json`,
/// replacing what a previous run left there (nothing when there are no frames).
pub fn write_cine(dir: &Path, frames: &[aorta_sim::render::Frame], frame_interval_s: f64) -> anyhow::Result<()> {
    if dir.join("cine.json").is_file() {
        std::fs::remove_dir_all(dir).with_context(|| format!("replacing {}", dir.display()))?;
    }
    if frames.is_empty() {
        return Ok(());
    }
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    let mut names = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        let name = format!("frame-{i:03}.png");
        aorta_sim::image::save_png_gray(&dir.join(&name), f.width, f.height, &f.pixels)?;
        names.push(name);
    }
    let index = CineIndex { frame_time_ms: frame_interval_s * 1000.0, mm_per_px: frames[0].mm_per_px, frames: names };
    std::fs::write(dir.join("cine.json"), serde_json::to_string_pretty(&index)? + "\n")?;
    Ok(())
}
