//! Training data from the simulator: frames and aorta masks over varied probe poses (on and off
//! the aorta, oblique, light and hard press, lifted off the skin), a scanner drawn per frame from
//! a [`ScannerDomain`] (domain randomisation: frequency, depth, gain, dynamic range, attenuation,
//! sector geometry, line density, aperture, pulse length, TGC) and breathing/pulse phases, split
//! **by patient** into train / val / test so no patient's anatomy leaks across splits.
//!
//! [`plan`] is pure (specs from a seed); [`write_dataset`] renders and writes the files;
//! [`load_split`] reads one split back (frames, masks and their [`ManifestRow`]s);
//! [`load_training_split`] does the same for training and model selection and refuses a set
//! marked [`EVALUATION_ONLY`] (such as the independent PyMUST phantoms of
//! `services/perception/scripts/`).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use aorta_sim::{Patient, ProbePose, ScannerSettings, Simulator};

use crate::randomise::ScannerDomain;

/// Dataset split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Split {
    /// Training patients.
    Train,
    /// Validation patients (checkpoint selection).
    Val,
    /// Held-out test patients.
    Test,
}

impl Split {
    /// Directory name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// Settings of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct DatasetSettings {
    /// Frames per patient.
    pub frames_per_patient: usize,
    /// Square frame side, px (the network input).
    pub size_px: usize,
    /// Seed of the poses and settings.
    pub seed: u64,
    /// Fraction of patients for validation.
    pub val_fraction: f64,
    /// Fraction of patients for the test split.
    pub test_fraction: f64,
    /// Ranges each frame's scanner is drawn from.
    pub scanner: ScannerDomain,
}

impl Default for DatasetSettings {
    fn default() -> Self {
        Self {
            frames_per_patient: 40,
            size_px: 256,
            seed: 1,
            val_fraction: 0.15,
            test_fraction: 0.15,
            scanner: ScannerDomain::default(),
        }
    }
}

/// Errors while building or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A setting is unusable.
    #[error("{0}")]
    Settings(String),
    /// The cohort directory has no patient files.
    #[error("{0}: no patient files (*.json) in the cohort directory")]
    EmptyCohort(PathBuf),
    /// The simulator refused (bad patient file, settings).
    #[error(transparent)]
    Sim(#[from] aorta_sim::SimError),
    /// Writing failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A dataset reserved for evaluation was given to training or model selection.
    #[error(
        "{path}: the dataset is marked purpose = {EVALUATION_ONLY} (an independent test set); \
         it must not be used for training or model selection — evaluate it with `aorta perception eval`"
    )]
    EvaluationOnly {
        /// The manifest.
        path: PathBuf,
    },
    /// A dataset being read is malformed.
    #[error("{path}: {reason}")]
    Data {
        /// The offending file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

impl DatasetSettings {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), DatasetError> {
        if !(1..=10_000).contains(&self.frames_per_patient) {
            return Err(DatasetError::Settings("frames per patient must be in 1..=10000".into()));
        }
        if !(64..=1024).contains(&self.size_px) {
            return Err(DatasetError::Settings("frame size must be in 64..=1024 px".into()));
        }
        let (v, t) = (self.val_fraction, self.test_fraction);
        if !(v >= 0.0 && t >= 0.0 && v + t < 1.0) {
            return Err(DatasetError::Settings("val + test fractions must be in [0, 1)".into()));
        }
        self.scanner.validate().map_err(DatasetError::Settings)
    }
}

/// The split of each of `n` patients (in the given order): a seeded permutation, the first
/// `test_fraction` to test, the next `val_fraction` to validation (each at least one patient when
/// the fraction is positive and there are three or more patients), the rest to training.
fn split_patients(n: usize, settings: &DatasetSettings) -> Vec<Split> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = aorta_sim::rng::SplitMix64::new(settings.seed ^ 0x5157_1175);
    for i in (1..n).rev() {
        order.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
    }
    let count = |f: f64| if f > 0.0 && n >= 3 { ((f * n as f64).round() as usize).max(1) } else { 0 };
    let (n_test, n_val) = (count(settings.test_fraction), count(settings.val_fraction));
    let mut split = vec![Split::Train; n];
    for (rank, &p) in order.iter().enumerate() {
        split[p] = if rank < n_test {
            Split::Test
        } else if rank < n_test + n_val {
            Split::Val
        } else {
            Split::Train
        };
    }
    split
}

/// What kind of view a sample is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum View {
    /// Probe over the aorta, roughly transverse.
    OnAorta,
    /// Probe over the aorta, rotated about the beam or tilted (elliptic section).
    Oblique,
    /// Probe beside the aorta (often not in the fan).
    OffAorta,
    /// Probe lifted off the skin (no coupling: no aorta visible).
    Lifted,
}

impl View {
    /// Name in the manifest.
    pub fn name(self) -> &'static str {
        match self {
            View::OnAorta => "on",
            View::Oblique => "oblique",
            View::OffAorta => "off",
            View::Lifted => "lifted",
        }
    }
}

/// One frame to render.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleSpec {
    /// Probe pose `x,y,z,rx,ry,rz` (mm, degrees), as `aorta sim frame --probe`.
    pub probe: [f64; 6],
    /// Probe force, N.
    pub force_n: f64,
    /// Time (breathing and pulse phase), s.
    pub t_s: f64,
    /// Scanner settings.
    pub scanner: ScannerSettings,
    /// View kind.
    pub view: View,
}

/// A probe face this far above the resting skin is not coupled (the simulator's rule), mm.
const LIFT_THRESHOLD_MM: f64 = 1.0;

/// The frames of patient `index` (pure: the same patient, index and settings give the same specs).
pub fn plan(patient: &Patient, index: usize, settings: &DatasetSettings) -> Vec<SampleSpec> {
    let mut rng = aorta_sim::rng::SplitMix64::new(settings.seed.wrapping_mul(0x9E37_79B9).wrapping_add(index as u64));
    let cl = &patient.aorta.centerline_mm;
    let (y0, y1) = (cl[0][1], cl[cl.len() - 1][1]);
    (0..settings.frames_per_patient)
        .map(|_| {
            let u = rng.uniform();
            let view = if u < 0.5 {
                View::OnAorta
            } else if u < 0.75 {
                View::Oblique
            } else if u < 0.92 {
                View::OffAorta
            } else {
                View::Lifted
            };
            let y = rng.range(y0 + 10.0, y1 - 10.0);
            let ax = patient.aorta_center(y)[0];
            let (x, z, rx, ry, rz) = match view {
                View::OnAorta => {
                    (ax + rng.range(-15.0, 15.0), 0.0, rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), rng.range(-8.0, 8.0))
                }
                View::Oblique => {
                    let rz = rng.range(15.0, 40.0) * if rng.chance(0.5) { 1.0 } else { -1.0 };
                    (ax + rng.range(-12.0, 12.0), 0.0, rng.range(-15.0, 15.0), rng.range(-12.0, 12.0), rz)
                }
                View::OffAorta => {
                    let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
                    (
                        ax + side * rng.range(35.0, 90.0),
                        0.0,
                        rng.range(-5.0, 5.0),
                        rng.range(-5.0, 5.0),
                        rng.range(-10.0, 10.0),
                    )
                }
                View::Lifted => (
                    ax + rng.range(-10.0, 10.0),
                    rng.range(LIFT_THRESHOLD_MM + 2.0, 15.0),
                    0.0,
                    0.0,
                    rng.range(-5.0, 5.0),
                ),
            };
            let force_n = if view == View::Lifted { 0.0 } else { rng.range(2.0, 20.0) };
            let scanner = settings.scanner.draw(&mut rng, settings.size_px);
            SampleSpec { probe: [x, y, z, rx, ry, rz], force_n, t_s: rng.range(0.0, 10.0), scanner, view }
        })
        .collect()
}

/// Whether a bowel-gas pocket lies under the probe (within 40 mm laterally).
fn gas_under_probe(patient: &Patient, probe: &[f64; 6]) -> bool {
    patient.bowel.iter().any(|g| {
        g.content == aorta_sim::patient::BowelContent::Gas
            && (g.center_mm[0] - probe[0]).hypot(g.center_mm[1] - probe[1]) < 40.0
    })
}

/// Counts of a written dataset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DatasetSummary {
    /// Patients per split.
    pub patients: HashMap<&'static str, usize>,
    /// Frames per split.
    pub frames: HashMap<&'static str, usize>,
    /// Frames with no aorta in the mask.
    pub frames_without_aorta: usize,
    /// Of those, frames whose labels cross the aorta but whose wall echoes are buried in the
    /// noise ([`aorta_sim::AortaEcho`]): the mask is left empty, as a sonographer would.
    pub frames_aorta_hidden: usize,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_owned(), source }
}

/// The patient files of a cohort directory, sorted by name.
fn cohort_files(cohort: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let files = aorta_sim::cohort::patient_files(cohort).map_err(io(cohort))?;
    if files.is_empty() {
        return Err(DatasetError::EmptyCohort(cohort.to_owned()));
    }
    Ok(files)
}

/// Renders the dataset of the cohort in `cohort` into `out` (`train/`, `val/`, `test/` with
/// `<patient>_<k>.png` and `<patient>_<k>.mask.png`, and `manifest.csv`), calling
/// `progress(done, total)` after each frame.
pub fn write_dataset(
    cohort: &Path,
    out: &Path,
    settings: &DatasetSettings,
    mut progress: impl FnMut(usize, usize),
) -> Result<DatasetSummary, DatasetError> {
    settings.validate()?;
    let files = cohort_files(cohort)?;
    let patients = files.iter().map(|f| Patient::load(f)).collect::<Result<Vec<_>, _>>()?;
    let splits = split_patients(patients.len(), settings);
    for s in [Split::Train, Split::Val, Split::Test] {
        let dir = out.join(s.name());
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    }
    let manifest_path = out.join("manifest.csv");
    let mut manifest = std::io::BufWriter::new(std::fs::File::create(&manifest_path).map_err(io(&manifest_path))?);
    writeln!(
        manifest,
        "split,patient,file,mask,view,aorta_visible,diameter_mm,ellipse_major_mm,bmi,gas,force_n,frequency_mhz,depth_mm,gain_db,dynamic_range_db,t_s,mm_per_px,attenuation_db_cm_mhz,sector_deg,radius_mm,lines,aperture_mm,pulse_cycles,tgc,aorta_echo_fraction"
    )
    .map_err(io(&manifest_path))?;
    let total = patients.len() * settings.frames_per_patient;
    let mut summary = DatasetSummary::default();
    let mut done = 0;
    for (i, (patient, split)) in patients.iter().zip(&splits).enumerate() {
        *summary.patients.entry(split.name()).or_default() += 1;
        for (k, spec) in plan(patient, i, settings).iter().enumerate() {
            let s = &spec.scanner;
            // Every frame has its own scanner; building one costs a few per cent of a render.
            let mut sim = Simulator::new(s.clone())?;
            let pose = ProbePose::from_xyz_rxyz_deg(spec.probe)?;
            let frame = sim.render_patient(patient, &pose, spec.force_n, spec.t_s, &aorta_sim::TissueState::default());
            let section = sim.section(patient, &pose, spec.force_n, spec.t_s);
            // A probe above the skin has no acoustic coupling: the image shows nothing, so neither
            // may the target mask.
            let coupled = spec.probe[2] <= LIFT_THRESHOLD_MM;
            let mut mask = frame.aorta_mask();
            // Nor may it outline an aorta whose wall echoes are buried in the noise (under gas,
            // deeper than this frequency reaches): there is nothing in the image to outline.
            let in_mask = mask.iter().any(|&m| m > 0);
            let hidden = coupled && in_mask && !frame.aorta_echo.visible();
            if !coupled || hidden {
                mask.iter_mut().for_each(|m| *m = 0);
            }
            let visible = in_mask && coupled && !hidden;
            summary.frames_without_aorta += usize::from(!visible);
            summary.frames_aorta_hidden += usize::from(hidden);
            let name = format!("{}_{k:04}", patient.id);
            let dir = out.join(split.name());
            let (img, msk) = (dir.join(format!("{name}.png")), dir.join(format!("{name}.mask.png")));
            aorta_sim::image::save_png_gray(&img, frame.width, frame.height, &frame.pixels)?;
            aorta_sim::image::save_png_gray(&msk, frame.width, frame.height, &mask)?;
            writeln!(
                manifest,
                "{},{},{}/{name}.png,{}/{name}.mask.png,{},{},{:.3},{:.3},{:.1},{},{:.2},{:.3},{:.1},{:.2},{:.1},{:.3},{:.6},{:.3},{:.1},{:.1},{},{:.1},{:.2},{},{:.3}",
                split.name(),
                patient.id,
                split.name(),
                split.name(),
                spec.view.name(),
                u8::from(visible),
                if visible { section.diameter_mm } else { 0.0 },
                if visible { section.ellipse_major_mm } else { 0.0 },
                patient.bmi,
                u8::from(gas_under_probe(patient, &spec.probe)),
                spec.force_n,
                s.frequency_mhz,
                s.depth_mm,
                s.gain_db,
                s.dynamic_range_db,
                spec.t_s,
                frame.mm_per_px,
                s.attenuation_db_cm_mhz,
                s.sector_deg,
                s.radius_mm,
                s.lines,
                s.aperture_mm,
                s.pulse_cycles,
                u8::from(s.tgc),
                frame.aorta_echo.fraction_above_noise(),
            )
            .map_err(io(&manifest_path))?;
            *summary.frames.entry(split.name()).or_default() += 1;
            done += 1;
            progress(done, total);
        }
    }
    manifest.flush().map_err(io(&manifest_path))?;
    Ok(summary)
}

/// One row of `manifest.csv` (written by [`write_dataset`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ManifestRow {
    /// `train`, `val` or `test`.
    pub split: String,
    /// Patient pseudonym.
    pub patient: String,
    /// Frame PNG, relative to the dataset.
    pub file: String,
    /// Mask PNG, relative to the dataset.
    pub mask: String,
    /// `on`, `oblique`, `off`, `lifted`.
    pub view: String,
    /// The mask is not empty.
    pub aorta_visible: bool,
    /// True section diameter (minor axis), mm.
    pub diameter_mm: f64,
    /// True section major axis, mm.
    pub ellipse_major_mm: f64,
    /// Patient BMI.
    pub bmi: f64,
    /// Bowel gas under the probe.
    pub gas: bool,
    /// Probe force, N.
    pub force_n: f64,
    /// Scanner frequency, MHz.
    pub frequency_mhz: f64,
    /// Imaging depth, mm.
    pub depth_mm: f64,
    /// Pixel spacing, mm.
    pub mm_per_px: f64,
    /// Optional `purpose` column: [`EVALUATION_ONLY`] marks a set that training refuses;
    /// empty when the column is absent (the simulator's own datasets).
    pub purpose: String,
    /// Optional look-alike vessel masks: each `<name>_mask` column other than `mask`
    /// (e.g. `sma_mask`, `ivc_mask`) gives `(name, PNG path relative to the dataset)`; a frame
    /// where that vessel is out of view leaves the cell empty and is not listed.
    pub look_alike_masks: Vec<(String, String)>,
}

/// The `purpose` of a dataset that may only be evaluated, never trained on or used for model
/// selection (issue 20: the independent simulator's frames).
pub const EVALUATION_ONLY: &str = "evaluation-only";

/// A vessel that can be mistaken for the aorta (superior mesenteric artery, inferior vena
/// cava), with its truth mask.
#[derive(Clone, Debug, PartialEq)]
pub struct LookAlike {
    /// Name from the manifest column (`sma`, `ivc`).
    pub name: String,
    /// Mask pixels (≥ 128 = the vessel), the frame's size.
    pub mask: Vec<u8>,
}

/// A frame, its mask and its manifest row.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Frame pixels (square).
    pub image: Vec<u8>,
    /// Mask pixels (255 = aorta).
    pub mask: Vec<u8>,
    /// Side, px.
    pub size: usize,
    /// Manifest row.
    pub row: ManifestRow,
    /// Look-alike vessels in view (empty unless the manifest has `<name>_mask` columns).
    pub look_alikes: Vec<LookAlike>,
}

/// Parses `manifest.csv` (header names, any column order).
fn read_manifest(data: &Path) -> Result<Vec<ManifestRow>, DatasetError> {
    let path = data.join("manifest.csv");
    let bad = |reason: String| DatasetError::Data { path: path.clone(), reason };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or_else(|| bad("empty manifest".into()))?.split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or_else(|| bad(format!("no column {name:?}")));
    let names = [
        "split",
        "patient",
        "file",
        "mask",
        "view",
        "aorta_visible",
        "diameter_mm",
        "ellipse_major_mm",
        "bmi",
        "gas",
        "force_n",
        "frequency_mhz",
        "depth_mm",
        "mm_per_px",
    ];
    let idx = names.iter().map(|n| col(n)).collect::<Result<Vec<_>, _>>()?;
    let purpose_col = header.iter().position(|h| *h == "purpose");
    let look_alike_cols: Vec<(String, usize)> = header
        .iter()
        .enumerate()
        .filter_map(|(i, h)| h.strip_suffix("_mask").filter(|n| !n.is_empty()).map(|n| (n.to_owned(), i)))
        .collect();
    let mut rows = Vec::new();
    for (k, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        let field = |c: usize| {
            f.get(idx[c]).copied().ok_or_else(|| bad(format!("line {}: missing column {:?}", k + 2, names[c])))
        };
        let num = |c: usize| -> Result<f64, DatasetError> {
            let s = field(c)?;
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("line {}: {:?} = {s:?} is not a number", k + 2, names[c])))
        };
        let flag = |c: usize| -> Result<bool, DatasetError> { Ok(num(c)? != 0.0) };
        rows.push(ManifestRow {
            split: field(0)?.to_owned(),
            patient: field(1)?.to_owned(),
            file: field(2)?.to_owned(),
            mask: field(3)?.to_owned(),
            view: field(4)?.to_owned(),
            aorta_visible: flag(5)?,
            diameter_mm: num(6)?,
            ellipse_major_mm: num(7)?,
            bmi: num(8)?,
            gas: flag(9)?,
            force_n: num(10)?,
            frequency_mhz: num(11)?,
            depth_mm: num(12)?,
            mm_per_px: num(13)?,
            purpose: purpose_col.and_then(|c| f.get(c)).map(|s| s.trim().to_owned()).unwrap_or_default(),
            look_alike_masks: look_alike_cols
                .iter()
                .filter_map(|(name, c)| {
                    f.get(*c).map(|s| s.trim()).filter(|s| !s.is_empty()).map(|s| (name.clone(), s.to_owned()))
                })
                .collect(),
        });
    }
    Ok(rows)
}

/// Loads the frames of one split.
pub fn load_split(data: &Path, split: Split) -> Result<Vec<Sample>, DatasetError> {
    let mut out = Vec::new();
    for row in read_manifest(data)?.into_iter().filter(|r| r.split == split.name()) {
        let load = |rel: &str| {
            let path = data.join(rel);
            aorta_sim::image::load_png_gray(&path).map_err(|e| DatasetError::Data { path, reason: e.to_string() })
        };
        let (w, h, image) = load(&row.file)?;
        let (mw, mh, mask) = load(&row.mask)?;
        if w != h || (mw, mh) != (w, h) {
            return Err(DatasetError::Data {
                path: data.join(&row.mask),
                reason: format!("frame {w}×{h} and mask {mw}×{mh} must be the same square size"),
            });
        }
        let mut look_alikes = Vec::with_capacity(row.look_alike_masks.len());
        for (name, rel) in &row.look_alike_masks {
            let (lw, lh, mask) = load(rel)?;
            if (lw, lh) != (w, h) {
                return Err(DatasetError::Data {
                    path: data.join(rel),
                    reason: format!("{name} mask {lw}×{lh} must be the frame's size {w}×{h}"),
                });
            }
            look_alikes.push(LookAlike { name: name.clone(), mask });
        }
        out.push(Sample { image, mask, size: w, row, look_alikes });
    }
    if out.is_empty() {
        return Err(DatasetError::Data {
            path: data.join("manifest.csv"),
            reason: format!("no {} frames", split.name()),
        });
    }
    Ok(out)
}

/// Loads one split for training or model selection: as [`load_split`], but a dataset any of
/// whose rows is marked [`EVALUATION_ONLY`] is refused, so no frame of an independent test set
/// can reach the weights or the choice of a checkpoint.
pub fn load_training_split(data: &Path, split: Split) -> Result<Vec<Sample>, DatasetError> {
    if read_manifest(data)?.iter().any(|r| r.purpose == EVALUATION_ONLY) {
        return Err(DatasetError::EvaluationOnly { path: data.join("manifest.csv") });
    }
    load_split(data, split)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patients_split_deterministically_and_disjointly() {
        let s = DatasetSettings::default();
        let a = split_patients(20, &s);
        assert_eq!(a, split_patients(20, &s));
        let count = |x: Split| a.iter().filter(|&&v| v == x).count();
        assert_eq!((count(Split::Train), count(Split::Val), count(Split::Test)), (14, 3, 3));
        assert_ne!(a, split_patients(20, &DatasetSettings { seed: 2, ..s.clone() }));
        assert_eq!(split_patients(3, &s).iter().filter(|&&v| v == Split::Train).count(), 1);
        assert!(DatasetSettings { val_fraction: 0.6, test_fraction: 0.5, ..s }.validate().is_err());
    }

    #[test]
    fn plan_is_reproducible_and_covers_every_view() {
        let p = aorta_sim::cohort::generate(4, 1).remove(0).patient;
        let s = DatasetSettings { frames_per_patient: 200, ..Default::default() };
        let a = plan(&p, 0, &s);
        assert_eq!(a, plan(&p, 0, &s));
        assert_ne!(a, plan(&p, 1, &s));
        for v in [View::OnAorta, View::Oblique, View::OffAorta, View::Lifted] {
            assert!(a.iter().filter(|x| x.view == v).count() >= 10, "{v:?}");
        }
        assert!(a.iter().all(|x| x.scanner.width_px == 256 && x.scanner.validate().is_ok()));
        assert!(a.iter().any(|x| x.force_n > 15.0) && a.iter().any(|x| x.force_n > 0.0 && x.force_n < 4.0));
    }

    #[test]
    fn malformed_manifests_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let err = |text: &str| {
            std::fs::write(dir.path().join("manifest.csv"), text).unwrap();
            read_manifest(dir.path()).unwrap_err().to_string()
        };
        assert!(err("").contains("empty manifest"));
        assert!(err("split,patient\n").contains("no column"));
        let header = "split,patient,file,mask,view,aorta_visible,diameter_mm,ellipse_major_mm,bmi,gas,force_n,frequency_mhz,depth_mm,mm_per_px";
        assert!(
            err(&format!("{header}\ntrain,P1,a.png,a.mask.png,on,1,x,20,25,0,5,3.5,160,0.6\n"))
                .contains("\"diameter_mm\"")
        );
        assert!(err(&format!("{header}\ntrain,P1\n")).contains("missing column"));
        std::fs::write(
            dir.path().join("manifest.csv"),
            format!("{header}\ntrain,P1,a.png,a.mask.png,on,1,20,20,25,0,5,3.5,160,0.6\n"),
        )
        .unwrap();
        assert!(load_split(dir.path(), Split::Train).unwrap_err().to_string().contains("a.png"));
        assert!(load_split(dir.path(), Split::Val).is_err());
    }

    /// Writes a one-frame dataset (16×16 frame, mask and SMA mask) with the given `purpose`.
    fn tiny_dataset(dir: &Path, purpose: &str) {
        let header = "split,patient,file,mask,view,aorta_visible,diameter_mm,ellipse_major_mm,bmi,gas,force_n,frequency_mhz,depth_mm,mm_per_px,purpose,sma_mask,ivc_mask";
        let row = format!("train,P1,a.png,a.mask.png,on,1,20,20,25,0,5,3.5,160,0.6,{purpose},a.sma.png,");
        std::fs::write(dir.join("manifest.csv"), format!("{header}\n{row}\n{}\n", row.replace("train", "val")))
            .unwrap();
        let mut sma = vec![0u8; 256];
        sma[17] = 255;
        for (name, px) in [("a.png", vec![90u8; 256]), ("a.mask.png", vec![0u8; 256]), ("a.sma.png", sma)] {
            aorta_sim::image::save_png_gray(&dir.join(name), 16, 16, &px).unwrap();
        }
    }

    #[test]
    fn evaluation_only_sets_are_refused_for_training_and_model_selection() {
        let dir = tempfile::tempdir().unwrap();
        tiny_dataset(dir.path(), EVALUATION_ONLY);
        for split in [Split::Train, Split::Val] {
            let err = load_training_split(dir.path(), split).unwrap_err();
            assert!(matches!(err, DatasetError::EvaluationOnly { .. }), "{err}");
            assert!(err.to_string().contains("evaluation-only"), "{err}");
        }
        // Evaluation still reads it, with its look-alike vessel masks.
        let samples = load_split(dir.path(), Split::Train).unwrap();
        assert_eq!(samples[0].row.purpose, EVALUATION_ONLY);
        assert_eq!(samples[0].look_alikes.len(), 1);
        assert_eq!(samples[0].look_alikes[0].name, "sma");
        assert_eq!(samples[0].look_alikes[0].mask[17], 255);
        // An ordinary set (no or another purpose) trains.
        let plain = tempfile::tempdir().unwrap();
        tiny_dataset(plain.path(), "");
        assert_eq!(load_training_split(plain.path(), Split::Val).unwrap().len(), 1);
        assert!(load_training_split(plain.path(), Split::Train).unwrap()[0].row.purpose.is_empty());
    }
}
