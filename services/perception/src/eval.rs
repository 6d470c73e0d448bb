//! Evaluation on held-out frames: Dice and IoU of the post-processed mask (the detected
//! component, what the service measures) against the simulator's truth, overall, per condition
//! and on the hardest tenth; false detections on frames without an aorta; diameter errors.
//!
//! Dice and IoU are means over frames whose truth shows an aorta (a missed aorta scores 0).
//! The **hardest tenth** is ranked by what the model finds hard on *another* set, the validation
//! split ([`Difficulty::learn`]): each frame's difficulty is the mean Dice shortfall `1 − Dice`
//! that the validation frames sharing its conditions (view, BMI, gas, frequency, depth,
//! elongation) had. It is fixed before the evaluated frames are predicted, so it
//! is not "the frames the model did worst on"; with no validation set there is no such figure.
//!
//! **Look-alikes.** Where the dataset names other vessels (`sma_mask`, `ivc_mask` columns, as
//! the independent PyMUST phantoms do), a detection is counted as *that vessel measured as the
//! aorta* when the detected centre lies inside its mask, or nearer its centroid than the true
//! aorta's centroid (see [`measured_as_look_alike`]): the superior mesenteric artery and the
//! inferior vena cava are the classic confusions of a transverse abdominal view.

use std::collections::BTreeMap;

use crate::dataset::{LookAlike, ManifestRow, Sample};
use crate::error::PerceptionError;
use crate::model::dice_iou;
use crate::segment::Segmenter;

/// Dice / IoU over a group of frames with an aorta.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct GroupMetrics {
    /// Mean Dice.
    pub dice: f64,
    /// Mean IoU.
    pub iou: f64,
    /// Frames.
    pub n: usize,
}

/// Diameter error statistics, mm.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct DiameterError {
    /// Median absolute error.
    pub median_abs_mm: f64,
    /// 95th percentile absolute error.
    pub p95_abs_mm: f64,
    /// Mean signed error (measured − true).
    pub bias_mm: f64,
    /// Frames.
    pub n: usize,
}

/// `aorta perception eval` output.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct EvalReport {
    /// Mean Dice over frames with an aorta.
    pub dice: f64,
    /// Mean IoU over frames with an aorta.
    pub iou: f64,
    /// Frames with an aorta.
    pub n: usize,
    /// Fraction of frames with an aorta where none was detected.
    pub missed_detection_rate: f64,
    /// Fraction of frames without an aorta where one was detected.
    pub false_detection_rate: f64,
    /// Frames without an aorta.
    pub n_without_aorta: usize,
    /// The hardest tenth of frames with an aorta, ranked by the validation set's difficulty
    /// (see the module docs); absent without one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hardest_tenth: Option<GroupMetrics>,
    /// Ellipse minor axis vs the true diameter, detected frames.
    pub diameter_minor_error: DiameterError,
    /// Minimum-enclosing-circle diameter vs the true diameter, detected `on` views.
    pub diameter_mec_error_on_views: DiameterError,
    /// Per condition: `view=…`, `gas`, `bmi<25`, `bmi 25-30`, `bmi>=30`, frequency, depth and
    /// elongation bands.
    pub by_condition: BTreeMap<String, GroupMetrics>,
    /// Fraction of frames with an aorta where one was detected (1 − missed detection rate).
    pub detection_rate: f64,
    /// Per look-alike vessel named by the dataset (`sma`, `ivc`): how often it was in view and
    /// how often it was measured as the aorta (module docs); empty for datasets without them.
    pub look_alikes: BTreeMap<String, LookAlikeReport>,
}

/// How often one look-alike vessel was measured as the aorta.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct LookAlikeReport {
    /// Frames with the vessel in view.
    pub frames: usize,
    /// Frames whose detection was this vessel (module docs).
    pub measured_as_aorta: usize,
    /// Those frames' files (relative to the dataset), for a look.
    pub files: Vec<String>,
}

/// Centroid (x, y) in px of the mask pixels ≥ 128 of a `size`-wide frame; `None` when empty.
fn centroid(mask: &[u8], size: usize) -> Option<[f64; 2]> {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for (i, _) in mask.iter().enumerate().filter(|(_, v)| **v >= 128) {
        sx += (i % size) as f64;
        sy += (i / size) as f64;
        n += 1;
    }
    (n > 0).then(|| [sx / n as f64, sy / n as f64])
}

/// Whether a detection centred at `centre_px` (frame px, x right, y down) is the look-alike
/// vessel rather than the aorta: the centre's pixel lies inside the vessel's mask, or it lies
/// outside the true aorta's mask (`aorta_mask`, ≥ 128; all zero when no aorta is in view) and
/// nearer the vessel's centroid than the aorta's.
pub fn measured_as_look_alike(centre_px: [f64; 2], aorta_mask: &[u8], vessel: &LookAlike, size: usize) -> bool {
    let (cx, cy) = (centre_px[0].round(), centre_px[1].round());
    let pixel = (cx >= 0.0 && cy >= 0.0 && (cx as usize) < size && (cy as usize) < size)
        .then(|| cy as usize * size + cx as usize);
    let on = |mask: &[u8]| pixel.and_then(|i| mask.get(i)).is_some_and(|&v| v >= 128);
    if on(&vessel.mask) {
        return true;
    }
    if on(aorta_mask) {
        return false;
    }
    let dist = |c: [f64; 2]| (c[0] - centre_px[0]).hypot(c[1] - centre_px[1]);
    match (centroid(&vessel.mask, size), centroid(aorta_mask, size)) {
        (Some(v), Some(a)) => dist(v) < dist(a),
        _ => false,
    }
}

/// What the model found hard on a validation set: the mean Dice shortfall per condition.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Difficulty {
    shortfall: BTreeMap<String, f64>,
}

impl Difficulty {
    /// Learns the difficulty of each condition from an evaluation of the validation split.
    pub fn learn(validation: &EvalReport) -> Difficulty {
        Difficulty { shortfall: validation.by_condition.iter().map(|(k, g)| (k.clone(), 1.0 - g.dice)).collect() }
    }

    /// A frame's difficulty: the mean shortfall of its conditions the validation set had (a
    /// condition it never saw counts as the mean over all conditions).
    fn of(&self, row: &ManifestRow) -> f64 {
        let mean_all = if self.shortfall.is_empty() {
            0.0
        } else {
            self.shortfall.values().sum::<f64>() / self.shortfall.len() as f64
        };
        let c = conditions(row);
        c.iter().map(|k| self.shortfall.get(k).copied().unwrap_or(mean_all)).sum::<f64>() / c.len() as f64
    }
}

/// The band of `v` among ascending `edges` (`name<e0`, `name e0-e1`, …, `name>=eN`).
fn band(name: &str, v: f64, edges: &[f64]) -> String {
    match edges.iter().position(|&e| v < e) {
        Some(0) => format!("{name}<{}", edges[0]),
        Some(i) => format!("{name} {}-{}", edges[i - 1], edges[i]),
        None => format!("{name}>={}", edges[edges.len() - 1]),
    }
}

fn conditions(row: &ManifestRow) -> Vec<String> {
    let elongation = if row.diameter_mm > 0.0 { row.ellipse_major_mm / row.diameter_mm } else { 1.0 };
    let mut c = vec![
        format!("view={}", row.view),
        band("frequency", row.frequency_mhz, &[3.0, 4.5]),
        band("depth", row.depth_mm, &[130.0, 180.0]),
        band("elongation", elongation, &[1.1, 1.3]),
    ];
    c.push(
        if row.bmi < 25.0 {
            "bmi<25"
        } else if row.bmi < 30.0 {
            "bmi 25-30"
        } else {
            "bmi>=30"
        }
        .into(),
    );
    if row.gas {
        c.push("gas".into());
    }
    c
}

fn group(scores: &[(f64, f64)]) -> GroupMetrics {
    let n = scores.len();
    let mean = |f: fn(&(f64, f64)) -> f64| if n == 0 { 0.0 } else { scores.iter().map(f).sum::<f64>() / n as f64 };
    GroupMetrics { dice: mean(|s| s.0), iou: mean(|s| s.1), n }
}

fn diameter_error(mut errors: Vec<f64>) -> DiameterError {
    let n = errors.len();
    if n == 0 {
        return DiameterError::default();
    }
    let bias = errors.iter().sum::<f64>() / n as f64;
    errors.iter_mut().for_each(|e| *e = e.abs());
    errors.sort_by(f64::total_cmp);
    let at = |q: f64| errors[((n - 1) as f64 * q).round() as usize];
    DiameterError { median_abs_mm: at(0.5), p95_abs_mm: at(0.95), bias_mm: bias, n }
}

/// Evaluates `segmenter` on `samples` (their side must be the model's input size); the hardest
/// tenth is ranked by `difficulty` when given.
pub fn evaluate(
    segmenter: &mut Segmenter,
    samples: &[Sample],
    difficulty: Option<&Difficulty>,
) -> Result<EvalReport, PerceptionError> {
    let n_in = segmenter.info().input_size;
    let mut scores: Vec<(f64, f64, f64)> = Vec::new(); // (difficulty, dice, iou)
    let mut by: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let (mut missed, mut false_detections, mut without) = (0usize, 0usize, 0usize);
    let (mut minor_err, mut mec_err) = (Vec::new(), Vec::new());
    let mut predicted = vec![false; n_in * n_in];
    let mut look_alikes: BTreeMap<String, LookAlikeReport> = BTreeMap::new();
    for s in samples {
        if s.size != n_in {
            return Err(PerceptionError::Frame(format!("{}: side {} but the model takes {n_in}", s.row.file, s.size)));
        }
        let m = segmenter.measure(&s.image, s.size, s.size, s.row.mm_per_px)?;
        for v in &s.look_alikes {
            let report = look_alikes.entry(v.name.clone()).or_default();
            report.frames += 1;
            if m.detected && measured_as_look_alike(m.center_px, &s.mask, v, s.size) {
                report.measured_as_aorta += 1;
                report.files.push(s.row.file.clone());
            }
        }
        if !s.row.aorta_visible {
            without += 1;
            false_detections += usize::from(m.detected);
            continue;
        }
        predicted.iter_mut().for_each(|p| *p = false);
        for &i in segmenter.last_component() {
            predicted[i] = true;
        }
        let truth: Vec<bool> = s.mask.iter().map(|&v| v >= 128).collect();
        let (dice, iou) = dice_iou(&predicted, &truth);
        missed += usize::from(!m.detected);
        if m.detected {
            minor_err.push(m.minor_diameter_mm - s.row.diameter_mm);
            if s.row.view == "on" {
                mec_err.push(m.mec_diameter_mm - s.row.diameter_mm);
            }
        }
        scores.push((difficulty.map_or(0.0, |d| d.of(&s.row)), dice, iou));
        for c in conditions(&s.row) {
            by.entry(c).or_default().push((dice, iou));
        }
    }
    let all: Vec<(f64, f64)> = scores.iter().map(|s| (s.1, s.2)).collect();
    let overall = group(&all);
    // Stable sort: equal difficulties keep the samples' order, so the tenth is reproducible.
    scores.sort_by(|a, b| b.0.total_cmp(&a.0));
    let tenth: Vec<(f64, f64)> = scores.iter().take(scores.len().div_ceil(10)).map(|s| (s.1, s.2)).collect();
    let hardest_tenth = difficulty.map(|_| group(&tenth));
    let ratio = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Ok(EvalReport {
        dice: overall.dice,
        iou: overall.iou,
        n: overall.n,
        missed_detection_rate: ratio(missed, overall.n),
        false_detection_rate: ratio(false_detections, without),
        n_without_aorta: without,
        hardest_tenth,
        diameter_minor_error: diameter_error(minor_err),
        diameter_mec_error_on_views: diameter_error(mec_err),
        by_condition: by.into_iter().map(|(k, v)| (k, group(&v))).collect(),
        detection_rate: if overall.n == 0 { 0.0 } else { 1.0 - ratio(missed, overall.n) },
        look_alikes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(view: &str, bmi: f64, gas: bool, minor: f64, major: f64) -> ManifestRow {
        ManifestRow {
            split: "test".into(),
            patient: "P".into(),
            file: "f.png".into(),
            mask: "f.mask.png".into(),
            view: view.into(),
            aorta_visible: minor > 0.0,
            diameter_mm: minor,
            ellipse_major_mm: major,
            bmi,
            gas,
            force_n: 5.0,
            frequency_mhz: 3.5,
            depth_mm: 160.0,
            mm_per_px: 0.6,
            purpose: String::new(),
            look_alike_masks: Vec::new(),
        }
    }

    #[test]
    fn difficulty_is_what_the_validation_set_found_hard() {
        let g = |dice: f64| GroupMetrics { dice, iou: dice, n: 10 };
        let validation = EvalReport {
            by_condition: [("view=oblique", g(0.6)), ("view=on", g(0.97)), ("gas", g(0.7)), ("bmi<25", g(0.95))]
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
            ..Default::default()
        };
        let d = Difficulty::learn(&validation);
        let easy = d.of(&row("on", 20.0, false, 20.0, 20.0));
        let hard = d.of(&row("oblique", 20.0, true, 20.0, 28.0));
        assert!(hard > easy, "{easy} {hard}");
        let c = conditions(&row("on", 31.0, true, 20.0, 20.0));
        for k in ["bmi>=30", "gas", "frequency 3-4.5", "depth 130-180", "elongation<1.1"] {
            assert!(c.contains(&k.to_string()), "{k} in {c:?}");
        }
        assert_eq!(band("depth", 200.0, &[130.0, 180.0]), "depth>=180");
    }

    #[test]
    fn diameter_errors_are_robust_statistics() {
        let e = diameter_error(vec![1.0, -1.0, 0.5, -0.5, 10.0]);
        assert_eq!((e.median_abs_mm, e.p95_abs_mm, e.n), (1.0, 10.0, 5));
        assert!((e.bias_mm - 2.0).abs() < 1e-12);
        assert_eq!(diameter_error(vec![]), DiameterError::default());
    }

    /// A `size`² mask with the disc of radius `r` px at (cx, cy).
    fn disc(size: usize, cx: f64, cy: f64, r: f64) -> Vec<u8> {
        (0..size * size)
            .map(|i| if ((i % size) as f64 - cx).hypot((i / size) as f64 - cy) <= r { 255 } else { 0 })
            .collect()
    }

    #[test]
    fn a_detection_on_the_sma_or_nearer_it_counts_as_the_look_alike() {
        let size = 64;
        let aorta = disc(size, 32.0, 42.0, 14.0);
        let sma = LookAlike { name: "sma".into(), mask: disc(size, 32.0, 20.0, 3.0) };
        let a = centroid(&aorta, size);
        assert!(a.is_some_and(|c| (c[0] - 32.0).abs() < 1e-9 && (c[1] - 42.0).abs() < 1e-9));
        // On the aorta: not the SMA, even at its anterior rim, nearer the SMA's centroid.
        assert!(!measured_as_look_alike([32.0, 42.0], &aorta, &sma, size));
        assert!(!measured_as_look_alike([32.0, 29.0], &aorta, &sma, size));
        // Inside the SMA's mask.
        assert!(measured_as_look_alike([33.0, 21.0], &aorta, &sma, size));
        // Outside both but nearer the SMA (a blob over it and the fat around it).
        assert!(measured_as_look_alike([32.0, 25.0], &aorta, &sma, size));
        // Outside both, nearer the aorta (beside it).
        assert!(!measured_as_look_alike([52.0, 44.0], &aorta, &sma, size));
        // No aorta in view: only the inside test; a centre off the frame is never inside.
        let none = vec![0; size * size];
        assert!(measured_as_look_alike([32.0, 20.0], &none, &sma, size));
        assert!(!measured_as_look_alike([32.0, 25.0], &none, &sma, size));
        assert!(!measured_as_look_alike([-5.0, 400.0], &aorta, &sma, size));
        // A vessel out of view (empty mask) never counts.
        let gone = LookAlike { name: "ivc".into(), mask: vec![0; size * size] };
        assert!(!measured_as_look_alike([32.0, 20.0], &aorta, &gone, size));
    }
}
