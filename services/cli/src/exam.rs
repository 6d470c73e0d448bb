//! `aorta simulate-exam` and `aorta simulate-cohort`: the planner's exam in-process in simulated
//! time, on one patient or on every patient of a folder.

use std::path::{Path, PathBuf};

use anyhow::Context;
use aorta_harness::simulate::{
    SimProgress, SimReport, SimulatedExam, SimulationSettings, StartPlacement, simulate_exam,
};
use aorta_perception::engine::EngineKind;
use aorta_perception::segment::{PostSettings, Segmenter};
use aorta_planner::settings::ExamSettings;
use aorta_sim::Patient;

/// Options shared by both commands.
#[derive(clap::Args, Clone)]
pub struct ExamOptions {
    /// Seed of the probe placement and the breathing phase at the start.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sweep cranio-caudally after measuring and report the largest diameter.
    #[arg(long)]
    sweep: bool,
    /// Put the MPC (both layers, as the `aorta mpc` service runs them) between the planner and the robot.
    #[arg(long)]
    with_mpc: bool,
    /// Exam settings (TOML, the planner's `[service.exam]` table); defaults when absent.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Perception model directory (default: the built-in model).
    #[arg(long)]
    model: Option<PathBuf>,
}

/// `aorta simulate-exam`.
#[derive(clap::Args)]
pub struct SimulateExamArgs {
    /// The patient (`aorta.patient.v2` JSON, or v1 upgraded on load).
    #[arg(long)]
    patient: PathBuf,
    /// Where to write the report (JSON); the best frame with its overlay goes next to it as PNG,
    /// the measurement's frames as `.cine/` (PNGs and `cine.json`, for `aorta dicom export`).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    options: ExamOptions,
}

/// `aorta simulate-cohort`.
#[derive(clap::Args)]
pub struct SimulateCohortArgs {
    /// Folder of patient files (`*.json`, e.g. from `aorta sim cohort`).
    #[arg(long)]
    dir: PathBuf,
    /// Results table (CSV), one row per patient; next to it: the summary (`.summary.json`), the
    /// Bland–Altman plot (`.bland-altman.png`) and the cost per iteration of the first six exams
    /// (`.costs.png`, thesis Fig. 26).
    #[arg(long)]
    out: PathBuf,
    /// Also write every exam's report.json into this folder.
    #[arg(long)]
    reports: Option<PathBuf>,
    /// Start every exam at the nominal placement (±5 mm) even where the folder's cohort.csv
    /// gives the operator's drawn start (`start_x_mm` … `start_rz_deg`).
    #[arg(long)]
    nominal_start: bool,
    #[command(flatten)]
    options: ExamOptions,
}

/// The operator's start per patient id from `aorta sim cohort`'s `cohort.csv` (its
/// `start_x_mm, start_y_mm, start_rx_deg, start_ry_deg, start_rz_deg` columns).
fn cohort_starts(csv: &str) -> anyhow::Result<std::collections::BTreeMap<String, StartPlacement>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| *h == name).ok_or_else(|| anyhow::anyhow!("cohort.csv: no column {name:?}"))
    };
    let id = col("id")?;
    let cols = ["start_x_mm", "start_y_mm", "start_rx_deg", "start_ry_deg", "start_rz_deg"].map(col);
    let cols: Vec<usize> = cols.into_iter().collect::<anyhow::Result<_>>()?;
    let mut starts = std::collections::BTreeMap::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let fields: Vec<&str> = line.split(',').collect();
        let value = |k: usize| -> anyhow::Result<f64> {
            let f = fields.get(k).ok_or_else(|| anyhow::anyhow!("cohort.csv line {}: too few columns", n + 2))?;
            let v: f64 =
                f.parse().map_err(|_| anyhow::anyhow!("cohort.csv line {}: {:?} is not a number", n + 2, f))?;
            anyhow::ensure!(v.is_finite(), "cohort.csv line {}: {f:?} is not finite", n + 2);
            Ok(v)
        };
        let v: Vec<f64> = cols.iter().map(|&k| value(k)).collect::<anyhow::Result<_>>()?;
        let name = fields.get(id).ok_or_else(|| anyhow::anyhow!("cohort.csv line {}: no id", n + 2))?;
        starts
            .insert((*name).to_owned(), StartPlacement { position_mm: [v[0], v[1]], rotation_deg: [v[2], v[3], v[4]] });
    }
    Ok(starts)
}

fn setup(o: &ExamOptions) -> anyhow::Result<(SimulationSettings, Segmenter)> {
    let mut exam = match &o.settings {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("--settings {}", p.display()))?;
            toml::from_str::<ExamSettings>(&text).with_context(|| format!("--settings {}", p.display()))?
        }
        None => ExamSettings::default(),
    };
    exam.sweep.enabled |= o.sweep;
    exam.validate()?;
    let seg = match &o.model {
        Some(m) => Segmenter::load(m, PostSettings::default()),
        None => Segmenter::builtin(PostSettings::default()),
    }?
    .with_engine(EngineKind::Tract)?;
    Ok((SimulationSettings { exam, seed: o.seed, with_mpc: o.with_mpc, ..SimulationSettings::default() }, seg))
}

fn run_one(
    patient: &Patient,
    settings: &SimulationSettings,
    seg: &mut Segmenter,
    label: &str,
) -> anyhow::Result<SimulatedExam> {
    let mut progress = |p: SimProgress| {
        eprint!("\r{label}: simulated {:5.1} s, {} frames", p.t_s, p.frames);
    };
    let run = simulate_exam(patient, seg, settings, &mut progress);
    eprint!("\r\x1b[2K");
    Ok(run?)
}

fn save_frame(path: &Path, exam: &SimulatedExam) -> anyhow::Result<()> {
    if let Some((frame, m)) = &exam.best_frame {
        let canvas = aorta_perception::overlay::preview(&frame.pixels, frame.width, frame.height, frame.mm_per_px, m);
        canvas.save_png(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    Ok(())
}

fn summary_line(r: &SimReport) -> String {
    let frames = r.measurement.map_or(String::new(), |q| {
        format!(
            ", {} frames used, {} rejected, IQR {:.1} mm",
            q.frames_used,
            q.rejected.total(),
            q.minor_diameter_iqr_mm
        )
    });
    let sweep = match (r.max_diameter_mm, r.max_diameter_y_mm, r.sweep_y_range_mm) {
        (Some(d), Some(y), Some([lo, hi])) => format!(", sweep y {lo:.0}..{hi:.0} mm: max {d:.1} mm at y {y:.0}"),
        _ => String::new(),
    };
    match (r.minor_diameter_mm, &r.failure) {
        (Some(d), _) => format!(
            "{}: {:.1} mm (true {:.1}), {}, L1 {} L2 {} layers {}, offset {:.1} mm, {:.1} s, max {:.1} N{frames}{sweep}",
            r.patient_id,
            d,
            r.truth.diameter_mm,
            r.classification.unwrap_or("-"),
            r.level1_iterations,
            r.level2_iterations,
            r.layers_used,
            r.final_offset_mm.unwrap_or(f64::NAN),
            r.exam_time_s,
            r.max_force_n
        ),
        (None, f) => {
            format!("{}: not measured ({}) after {:.1} s", r.patient_id, f.as_deref().unwrap_or("?"), r.exam_time_s)
        }
    }
}

/// `aorta simulate-exam`.
pub fn run_exam(args: SimulateExamArgs) -> anyhow::Result<std::process::ExitCode> {
    let (settings, mut seg) = setup(&args.options)?;
    let patient = Patient::load(&args.patient)?;
    let exam = run_one(&patient, &settings, &mut seg, &patient.id)?;
    let json = serde_json::to_string_pretty(&exam.report)?;
    std::fs::write(&args.out, json + "\n").with_context(|| format!("--out {}", args.out.display()))?;
    save_frame(&args.out.with_extension("png"), &exam)?;
    crate::dicom::write_cine(&args.out.with_extension("cine"), &exam.cine, exam.frame_interval_s)?;
    eprintln!("{}", summary_line(&exam.report));
    Ok(std::process::ExitCode::SUCCESS)
}

/// Percentile `q` of sorted values (nearest rank; NaN for none).
fn percentile(sorted: &[f64], q: f64) -> f64 {
    aorta_runtime::percentile(sorted, q).unwrap_or(f64::NAN)
}

/// The cohort's summary statistics (the screening targets: measured share, diameter error,
/// missed aneurysms, exam time, contact force).
#[derive(serde::Serialize)]
struct CohortSummary {
    patients: usize,
    measured: usize,
    measured_pct: f64,
    minor_abs_error_median_mm: f64,
    minor_abs_error_p95_mm: f64,
    mec_abs_error_median_mm: f64,
    minor_bias_mm: f64,
    minor_limits_of_agreement_mm: [f64; 2],
    /// Patients whose largest true diameter (anywhere along the aorta) is ≥ 30 mm.
    aneurysms_true: usize,
    /// Of those, classified normal (or not measured).
    aneurysms_classified_normal: usize,
    /// Patients whose true diameter at the measured section is ≥ 30 mm, classified normal.
    aneurysms_at_section_classified_normal: usize,
    exam_time_median_s: f64,
    exam_time_max_s: f64,
    max_force_n: f64,
    /// Exams that found the aorta but ended "measurement not consistent" (no diameter).
    not_consistent: usize,
    /// Median over the measured exams of the measuring frames used.
    frames_used_median: f64,
    /// Median over the measured exams of the measuring frames rejected.
    frames_rejected_median: f64,
    /// Median over the measured exams of the used frames' diameter interquartile range, mm.
    minor_iqr_median_mm: f64,
    /// Median cranio-caudal extent of the sweeps (patient y, lowest to highest section), mm.
    sweep_extent_median_mm: f64,
    /// Swept exams whose largest section lies within 10 % of the largest true diameter.
    sweep_max_within_10pct: usize,
    /// Swept exams.
    swept: usize,
    /// Thesis Table 4 analogue: level-1 grid points visited, `[min, median, max]` over exams.
    level1_iterations: [f64; 3],
    /// Level-2 centring iterations, `[min, median, max]` over exams that reached level 2.
    level2_iterations: [f64; 3],
    /// Share of exams that needed more than one level-1 grid point, %.
    level1_more_than_one_pct: f64,
    /// Share of exams that needed a deeper layer (more force) than the first, %.
    deeper_layer_pct: f64,
    /// Distance of the aorta's centre from the image centre at the end, `[min, median, max]` mm
    /// over the measured exams (thesis Table 4: 9.4–23.1 mm, requirement < 25 mm).
    final_offset_mm: [f64; 3],
    /// Measured exams ending more than 25 mm from the image centre.
    final_offset_over_25mm: usize,
    /// Patients with BMI ≥ 35, and of those measured.
    bmi_ge_35: [usize; 2],
}

fn pct(count: usize, of: usize) -> f64 {
    100.0 * count as f64 / of.max(1) as f64
}

/// `[min, median, max]` of `values` (NaNs for none).
fn spread3(values: impl Iterator<Item = f64>) -> [f64; 3] {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    [v.first().copied().unwrap_or(f64::NAN), percentile(&v, 0.5), v.last().copied().unwrap_or(f64::NAN)]
}

/// The median of `values` (NaN for none).
fn median_of(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    percentile(&v, 0.5)
}

fn summarise(reports: &[SimReport], bmi: &std::collections::BTreeMap<String, f64>) -> CohortSummary {
    let measured: Vec<&SimReport> = reports.iter().filter(|r| r.detected).collect();
    let errors: Vec<f64> =
        measured.iter().filter_map(|r| r.minor_diameter_mm.map(|d| d - r.truth.diameter_mm)).collect();
    let mut abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let mut mec: Vec<f64> =
        measured.iter().filter_map(|r| r.mec_diameter_mm.map(|d| (d - r.truth.diameter_mm).abs())).collect();
    mec.sort_by(f64::total_cmp);
    let n = errors.len().max(1) as f64;
    let bias = errors.iter().sum::<f64>() / n;
    let sd = (errors.iter().map(|e| (e - bias).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    let mut times: Vec<f64> = reports.iter().map(|r| r.exam_time_s).collect();
    times.sort_by(f64::total_cmp);
    let aneurysm = |r: &&SimReport| r.truth.classification.starts_with("aneurysm");
    CohortSummary {
        patients: reports.len(),
        measured: measured.len(),
        measured_pct: 100.0 * measured.len() as f64 / reports.len().max(1) as f64,
        minor_abs_error_median_mm: percentile(&abs, 0.5),
        minor_abs_error_p95_mm: percentile(&abs, 0.95),
        mec_abs_error_median_mm: percentile(&mec, 0.5),
        minor_bias_mm: bias,
        minor_limits_of_agreement_mm: [bias - 1.96 * sd, bias + 1.96 * sd],
        aneurysms_true: reports.iter().filter(aneurysm).count(),
        aneurysms_classified_normal: reports
            .iter()
            .filter(aneurysm)
            .filter(|r| r.classification.is_none_or(|c| c == "normal"))
            .count(),
        aneurysms_at_section_classified_normal: measured
            .iter()
            .filter(|r| r.truth.diameter_mm >= 30.0 && r.classification == Some("normal"))
            .count(),
        exam_time_median_s: percentile(&times, 0.5),
        exam_time_max_s: times.last().copied().unwrap_or(f64::NAN),
        max_force_n: reports.iter().map(|r| r.max_force_n).fold(0.0, f64::max),
        not_consistent: reports.iter().filter(|r| r.measurement.is_some_and(|q| !q.consistent)).count(),
        frames_used_median: median_of(measured.iter().filter_map(|r| r.measurement.map(|q| q.frames_used as f64))),
        frames_rejected_median: median_of(
            measured.iter().filter_map(|r| r.measurement.map(|q| q.rejected.total() as f64)),
        ),
        minor_iqr_median_mm: median_of(measured.iter().filter_map(|r| r.measurement.map(|q| q.minor_diameter_iqr_mm))),
        sweep_extent_median_mm: median_of(reports.iter().filter_map(|r| r.sweep_y_range_mm.map(|y| y[1] - y[0]))),
        sweep_max_within_10pct: reports
            .iter()
            .filter(|r| {
                r.max_diameter_mm.is_some_and(|d| (d - r.truth.max_diameter_mm).abs() <= 0.1 * r.truth.max_diameter_mm)
            })
            .count(),
        swept: reports.iter().filter(|r| r.max_diameter_mm.is_some()).count(),
        level1_iterations: spread3(reports.iter().map(|r| r.level1_iterations as f64)),
        level2_iterations: spread3(
            reports.iter().filter(|r| r.level2_iterations > 0).map(|r| r.level2_iterations as f64),
        ),
        level1_more_than_one_pct: pct(reports.iter().filter(|r| r.level1_iterations > 1).count(), reports.len()),
        deeper_layer_pct: pct(reports.iter().filter(|r| r.layers_used > 1).count(), reports.len()),
        final_offset_mm: spread3(measured.iter().filter_map(|r| r.final_offset_mm)),
        final_offset_over_25mm: measured.iter().filter(|r| r.final_offset_mm.is_some_and(|o| o > 25.0)).count(),
        bmi_ge_35: {
            let obese = |r: &SimReport| bmi.get(&r.patient_id).is_some_and(|b| *b >= 35.0);
            [reports.iter().filter(|r| obese(r)).count(), measured.iter().filter(|r| obese(r)).count()]
        },
    }
}

/// The CSV's columns, in [`csv_row`]'s order.
const CSV_HEADER: &str = "patient,detected,mec_diameter_mm,minor_diameter_mm,classification,true_diameter_mm,true_class,\
level1_iterations,level2_iterations,layers_used,final_offset_mm,exam_time_s,max_force_n,true_max_diameter_mm,\
sweep_max_diameter_mm,restarts,frames_used,frames_rejected,rejected_not_detected,rejected_low_confidence,\
rejected_size_jump,rejected_shape_jump,rejected_position_jump,minor_diameter_iqr_mm,measuring_window_s,\
true_max_diameter_y_mm,sweep_max_diameter_y_mm,sweep_from_y_mm,sweep_to_y_mm,sweep_caudal_end,sweep_cranial_end,failure\n";

fn csv_row(r: &SimReport) -> String {
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.2}"));
    let q = r.measurement.as_ref();
    let count =
        |f: &dyn Fn(&aorta_planner::exam::MeasurementQuality) -> usize| q.map_or(String::new(), |q| f(q).to_string());
    let end = |e: &Option<aorta_planner::exam::SweepEnd>| {
        e.as_ref().map_or(String::new(), |e| {
            serde_json::to_value(e.status).ok().and_then(|v| v.as_str().map(str::to_owned)).unwrap_or_default()
        })
    };
    let quality = [
        count(&|q| q.frames_used),
        count(&|q| q.rejected.total()),
        count(&|q| q.rejected.not_detected),
        count(&|q| q.rejected.low_confidence),
        count(&|q| q.rejected.size_jump),
        count(&|q| q.rejected.shape_jump),
        count(&|q| q.rejected.position_jump),
        opt(q.map(|q| q.minor_diameter_iqr_mm)),
        opt(q.map(|q| q.window_s)),
    ]
    .join(",");
    let sweep = [
        format!("{:.1}", r.truth.max_diameter_y_mm),
        opt(r.max_diameter_y_mm),
        opt(r.sweep_y_range_mm.map(|y| y[0])),
        opt(r.sweep_y_range_mm.map(|y| y[1])),
        end(&r.sweep_caudal_end),
        end(&r.sweep_cranial_end),
    ]
    .join(",");
    format!(
        "{},{},{},{},{},{:.2},{},{},{},{},{},{:.2},{:.2},{:.1},{},{},{quality},{sweep},{}\n",
        r.patient_id,
        r.detected,
        opt(r.mec_diameter_mm),
        opt(r.minor_diameter_mm),
        r.classification.unwrap_or(""),
        r.truth.diameter_mm,
        r.truth.classification,
        r.level1_iterations,
        r.level2_iterations,
        r.layers_used,
        opt(r.final_offset_mm),
        r.exam_time_s,
        r.max_force_n,
        r.truth.max_diameter_mm,
        opt(r.max_diameter_mm),
        r.restarts,
        r.failure.as_deref().unwrap_or("").replace(',', ";"),
    )
}

/// `aorta simulate-cohort`.
pub fn run_cohort(args: SimulateCohortArgs) -> anyhow::Result<std::process::ExitCode> {
    let (settings, mut seg) = setup(&args.options)?;
    let files = aorta_sim::cohort::patient_files(&args.dir).with_context(|| format!("--dir {}", args.dir.display()))?;
    let patients: Vec<Patient> = files.iter().map(|f| Patient::load(f)).collect::<Result<_, _>>()?;
    let bmi: std::collections::BTreeMap<String, f64> = patients.iter().map(|p| (p.id.clone(), p.bmi)).collect();
    if patients.is_empty() {
        anyhow::bail!("--dir {}: no patient files (*.json)", args.dir.display());
    }
    if let Some(dir) = &args.reports {
        std::fs::create_dir_all(dir).with_context(|| format!("--reports {}", dir.display()))?;
    }
    let cohort_csv = args.dir.join("cohort.csv");
    let starts = if args.nominal_start || !cohort_csv.exists() {
        std::collections::BTreeMap::new()
    } else {
        let text = std::fs::read_to_string(&cohort_csv).with_context(|| cohort_csv.display().to_string())?;
        let starts = cohort_starts(&text).with_context(|| cohort_csv.display().to_string())?;
        eprintln!("operator's start placements from {} ({} patients)", cohort_csv.display(), starts.len());
        starts
    };
    let mut csv = String::from(CSV_HEADER);
    let mut reports = Vec::with_capacity(patients.len());
    let n = patients.len();
    for (i, p) in patients.iter().enumerate() {
        let settings = SimulationSettings { placement: starts.get(&p.id).copied(), ..settings.clone() };
        let exam = run_one(p, &settings, &mut seg, &format!("[{}/{n}] {}", i + 1, p.id))?;
        eprintln!("[{}/{n}] {}", i + 1, summary_line(&exam.report));
        if let Some(dir) = &args.reports {
            let path = dir.join(format!("{}.json", p.id));
            std::fs::write(&path, serde_json::to_string_pretty(&exam.report)? + "\n")?;
            save_frame(&path.with_extension("png"), &exam)?;
        }
        csv.push_str(&csv_row(&exam.report));
        reports.push(exam.report);
    }
    std::fs::write(&args.out, csv).with_context(|| format!("--out {}", args.out.display()))?;
    let summary = summarise(&reports, &bmi);
    let pairs: Vec<(f64, f64)> = reports
        .iter()
        .filter_map(|r| r.minor_diameter_mm.map(|d| ((d + r.truth.diameter_mm) / 2.0, d - r.truth.diameter_mm)))
        .collect();
    let ba = args.out.with_extension("bland-altman.png");
    crate::plots::bland_altman(
        &ba,
        &pairs,
        summary.minor_bias_mm,
        summary.minor_limits_of_agreement_mm,
        "obliquity-corrected diameter vs truth (Bland-Altman)",
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", ba.display()))?;
    let costs: Vec<(String, Vec<f64>)> =
        reports.iter().take(6).map(|r| (r.patient_id.clone(), r.costs.clone())).collect();
    let fig = args.out.with_extension("costs.png");
    crate::plots::cost_figure(&fig, &costs).map_err(|e| anyhow::anyhow!("{}: {e}", fig.display()))?;
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(args.out.with_extension("summary.json"), json.clone() + "\n")?;
    println!("{json}");
    Ok(std::process::ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_operators_starts_are_read_back_from_cohort_csv() {
        let members = aorta_sim::cohort::generate(3, 6);
        let starts = cohort_starts(&aorta_sim::cohort::summary_csv(&members)).expect("parses");
        assert_eq!(starts.len(), 6);
        for m in &members {
            let s = starts[&m.patient.id];
            assert_eq!(s.position_mm, m.draws.start.position_mm);
            assert_eq!(s.rotation_deg, m.draws.start.rotation_deg);
        }
        let e = cohort_starts("id,start_x_mm\nP1,3\n").unwrap_err();
        assert!(e.to_string().contains("start_y_mm"), "{e}");
        let e = cohort_starts("id,start_x_mm,start_y_mm,start_rx_deg,start_ry_deg,start_rz_deg\nP1,3,NaN,0,0,0\n")
            .unwrap_err();
        assert!(e.to_string().contains("line 2"), "{e}");
    }
}
