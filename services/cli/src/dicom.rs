//! `aorta dicom export`: an exam's DICOM objects (ultrasound image of the best frame, cine of the
//! measurement, Enhanced SR; `aorta_dicom`) written to a folder, readable by any DICOM tool.
//!
//! Offline from an `aorta simulate-exam` report: `REPORT.json`, its best frame `REPORT.png` and
//! the measurement's frames `REPORT.cine/` (written beside it by simulate-exam). From a running
//! system with `--exam ID`: the objects the gateway made from the live exam, read from its
//! outbox (`service.pacs.outbox`).
//!
//! `aorta dicom send` sends files with C-STORE (over TLS with `--tls-ca`); `aorta bench dicom`
//! times export + C-STORE of one exam against a PACS.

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
    #[command(flatten)]
    peer: PeerArgs,
    /// Connection, read and write timeout, s.
    #[arg(long, default_value_t = 10.0)]
    timeout_s: f64,
    /// Files, or folders whose `.dcm` files are sent.
    #[arg(required = true)]
    paths: Vec<PathBuf>,
}

/// The PACS to associate with.
#[derive(clap::Args)]
pub struct PeerArgs {
    /// The PACS's storage SCP, `host:port`.
    #[arg(long)]
    to: String,
    /// The PACS's AE title.
    #[arg(long, default_value = "ORTHANC")]
    called_ae: String,
    /// Our AE title.
    #[arg(long, default_value = "AORTA")]
    calling_ae: String,
    #[command(flatten)]
    tls: TlsArgs,
}

impl PeerArgs {
    /// The association settings, with `timeout_s` for connecting, reading and writing.
    fn pacs(&self, timeout_s: f64) -> anyhow::Result<aorta_dicom::store::Pacs> {
        if !(timeout_s.is_finite() && timeout_s > 0.0) {
            bail!("--timeout-s {timeout_s} is not a positive number of seconds");
        }
        for (name, ae) in [("--called-ae", &self.called_ae), ("--calling-ae", &self.calling_ae)] {
            if ae.trim().is_empty() || ae.len() > 16 || !ae.is_ascii() || ae.contains('\\') {
                bail!("{name} {ae:?}: an AE title is 1 to 16 ASCII characters without a backslash");
            }
        }
        Ok(aorta_dicom::store::Pacs {
            address: self.to.clone(),
            called_ae_title: self.called_ae.clone(),
            calling_ae_title: self.calling_ae.clone(),
            timeout: std::time::Duration::from_secs_f64(timeout_s),
            tls: self.tls.tls(&self.to)?,
        })
    }
}

/// TLS for the association (PS3.15 B.1).
#[derive(clap::Args)]
pub struct TlsArgs {
    /// The CA certificate(s) of the PACS, PEM: the association runs over TLS.
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Our certificate, PEM (with --tls-key), when the PACS asks for one.
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// Our private key, PEM.
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// The name in the PACS's certificate (default: the host of --to).
    #[arg(long)]
    tls_server_name: Option<String>,
}

impl TlsArgs {
    fn tls(&self, to: &str) -> anyhow::Result<Option<aorta_dicom::store::Tls>> {
        let Some(ca) = &self.tls_ca else {
            if self.tls_cert.is_some() || self.tls_server_name.is_some() {
                bail!("--tls-cert, --tls-key and --tls-server-name need --tls-ca");
            }
            return Ok(None);
        };
        let read = |p: &PathBuf| std::fs::read(p).with_context(|| p.display().to_string());
        let ca = read(ca)?;
        let identity = match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => Some((read(c)?, read(k)?)),
            _ => None,
        };
        let host = to.rsplit_once(':').map_or(to, |(h, _)| h);
        let name = self.tls_server_name.as_deref().unwrap_or(host);
        let identity = identity.as_ref().map(|(c, k)| (c.as_slice(), k.as_slice()));
        Ok(Some(aorta_dicom::store::Tls::from_pem(&ca, identity, name)?))
    }
}

#[derive(clap::Args)]
pub struct ExportArgs {
    /// An `aorta simulate-exam` report (JSON); its `.png` and `.cine/` beside it are used when present.
    #[arg(long, required_unless_present = "exam", conflicts_with = "exam")]
    report: Option<PathBuf>,
    /// A live exam's ID: its objects as the gateway made them (read from the gateway's outbox).
    #[arg(long)]
    exam: Option<String>,
    /// The gateway's outbox (its `service.pacs.outbox`), for --exam.
    #[arg(long, default_value = ".aorta/dicom-outbox.sqlite")]
    outbox: PathBuf,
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
    let pacs = a.peer.pacs(a.timeout_s)?;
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

/// The objects of live exam `exam` from the gateway's outbox, written to `out`.
fn export_live(exam: &str, outbox: &Path, out: &Path) -> anyhow::Result<std::process::ExitCode> {
    if !outbox.is_file() {
        bail!(
            "--outbox {}: no such file (the gateway's service.pacs.outbox; run this where the gateway runs)",
            outbox.display()
        );
    }
    let outbox = aorta_dicom::outbox::Outbox::open(outbox, aorta_dicom::outbox::RetrySettings::default())?;
    let objects = outbox.objects(exam)?;
    if objects.is_empty() {
        bail!("exam {exam}: no DICOM objects in the outbox (not an exam of this gateway, or it measured nothing)");
    }
    std::fs::create_dir_all(out).with_context(|| format!("--out {}", out.display()))?;
    for o in &objects {
        let path = out.join(&o.file_name);
        outbox
            .object(&o.sop_instance_uid)?
            .write_to_file(&path)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("{}  {}  {}  ({})", path.display(), o.sop_class_uid, o.sop_instance_uid, o.delivery.as_str());
    }
    Ok(std::process::ExitCode::SUCCESS)
}

fn export(a: ExportArgs) -> anyhow::Result<std::process::ExitCode> {
    let report_path = match (&a.report, &a.exam) {
        (_, Some(exam)) => return export_live(exam, &a.outbox, &a.out),
        (Some(r), None) => r.clone(),
        (None, None) => bail!("--report or --exam is needed"),
    };
    let uids = UidScheme::new(&a.uid_root).context("--uid-root")?;
    let text = std::fs::read_to_string(&report_path).with_context(|| format!("--report {}", report_path.display()))?;
    let report: Value =
        serde_json::from_str(&text).with_context(|| format!("--report {}: not JSON", report_path.display()))?;
    let started_ns = match a.started_ns {
        Some(ns) => ns,
        None => {
            let modified = std::fs::metadata(&report_path).and_then(|m| m.modified())?;
            modified.duration_since(std::time::UNIX_EPOCH)?.as_nanos() as u64
        }
    };
    let doc = document(&report, &report_path, &a, started_ns)?;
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
fn document(report: &Value, path: &Path, a: &ExportArgs, started_ns: u64) -> anyhow::Result<ExamDocument> {
    if report.get("exam_id").is_some() && report.get("seed").is_none() {
        bail!(
            "{}: a live exam's report; export it with --exam {} on the gateway's host (its objects are in the \
             gateway's outbox) — --report reads `aorta simulate-exam` reports",
            path.display(),
            report["exam_id"].as_str().unwrap_or("ID")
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
    let png = path.with_extension("png");
    let best_frame = if png.is_file() {
        let mm_per_px = number(report, "best_frame_mm_per_px", path)?;
        Some(read_rgb(&png, mm_per_px)?)
    } else {
        None
    };
    let cine_dir = path.with_extension("cine");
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

/// `aorta bench dicom`: export + C-STORE of one exam, timed.
#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(flatten)]
    peer: PeerArgs,
    /// Frames of the cine (512 × 512, as the scanner's).
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Exams sent (each with its own UIDs, so the PACS stores each).
    #[arg(long, default_value_t = 5)]
    runs: usize,
}

/// Times, for `runs` exams of a 512² best frame and a `frames`-frame cine: making the three
/// objects (`aorta_dicom::exam_objects`) and sending them in one association. JSON on stdout.
pub fn bench(a: BenchArgs) -> anyhow::Result<std::process::ExitCode> {
    if a.runs == 0 || a.frames == 0 || a.frames > 1000 {
        bail!("--runs must be ≥ 1 and --frames within 1..=1000");
    }
    let pacs = a.peer.pacs(30.0)?;
    let uids = UidScheme::new("2.25")?;
    let (w, h) = (512u32, 512u32);
    // Speckle-like bytes (an LCG): the objects are uncompressed, so only their size matters.
    let mut x = 0x2545_f491_u32;
    let mut noise = |n: usize| -> Vec<u8> {
        (0..n)
            .map(|_| {
                x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (x >> 24) as u8
            })
            .collect()
    };
    let rgb = noise((w * h * 3) as usize);
    let frames: Vec<Vec<u8>> = (0..a.frames).map(|_| noise((w * h) as usize)).collect();
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_nanos() as u64;
    let (mut export_s, mut store_s, mut total_s) = (Vec::new(), Vec::new(), Vec::new());
    for run in 0..a.runs {
        let doc = ExamDocument {
            exam_key: format!("bench:{stamp}:{run}"),
            study_id: format!("BENCH-{run}"),
            started_ns: stamp,
            patient: Patient { id: "BENCH-1".into(), ..Patient::default() },
            device: Device {
                manufacturer: "aorta project".into(),
                model: "aorta bench".into(),
                serial_number: "bench".into(),
                software_version: format!("aorta {}", env!("CARGO_PKG_VERSION")),
                institution: None,
            },
            findings: Findings {
                mec_diameter_mm: 21.0,
                minor_diameter_mm: 20.0,
                classification: "normal".into(),
                recommendation: "Normal aortic diameter: no further screening needed.".into(),
            },
            best_frame: Some(RgbImage { width: w, height: h, mm_per_px: 0.3125, rgb: rgb.clone() }),
            cine: Some(Cine { width: w, height: h, mm_per_px: 0.3125, frame_time_ms: 33.3, frames: frames.clone() }),
        };
        let t0 = std::time::Instant::now();
        let objects = aorta_dicom::exam_objects(&doc, &uids)?;
        let t1 = std::time::Instant::now();
        let refs: Vec<_> = objects.iter().map(|o| &o.object).collect();
        let statuses = aorta_dicom::store::store(&pacs, &refs)?;
        let t2 = std::time::Instant::now();
        if let Some(s) = statuses.iter().find(|s| !s.stored()) {
            bail!("the PACS refused {}: 0x{:04X} {}", s.sop_instance_uid, s.status, s.meaning());
        }
        export_s.push((t1 - t0).as_secs_f64());
        store_s.push((t2 - t1).as_secs_f64());
        total_s.push((t2 - t0).as_secs_f64());
        eprintln!("run {}/{}: export {:.3} s, C-STORE {:.3} s", run + 1, a.runs, export_s[run], store_s[run]);
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        serde_json::json!({ "median": v[v.len() / 2], "max": v[v.len() - 1], "min": v[0] })
    };
    let pixel_bytes = (w * h * 3) as usize + a.frames * (w * h) as usize;
    let report = serde_json::json!({
        "benchmark": "dicom export + C-STORE of one exam",
        "pacs": a.peer.to, "tls": a.peer.tls.tls_ca.is_some(),
        "frames": a.frames, "runs": a.runs, "pixel_bytes": pixel_bytes,
        "export_s": stats(&mut export_s), "store_s": stats(&mut store_s), "total_s": stats(&mut total_s),
        "target_total_s": 2.0,
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(std::process::ExitCode::SUCCESS)
}
