//! JSON views of messages for people and browsers (`aorta exam --wait`, the gateway's API):
//! enums by name, durations in seconds.

use serde_json::{Value, json};

use crate::v1;

/// An exam report as JSON.
pub fn exam_report(r: &v1::ExamReport) -> Value {
    let outcome = v1::ExamOutcome::try_from(r.outcome).map_or("unknown".into(), |o| format!("{o:?}").to_lowercase());
    let class = v1::AortaClassification::try_from(r.classification).map_or("unknown".into(), |c| format!("{c:?}"));
    json!({
        "exam_id": r.exam_id,
        "patient_pseudonym": r.patient_pseudonym,
        "outcome": outcome,
        "reason": r.reason,
        "mec_diameter_mm": r.mec_diameter_mm,
        "ellipse_minor_mm": r.ellipse_minor_mm,
        "classification": class,
        "recommendation": r.recommendation,
        "max_force_n": r.max_force_n,
        "iterations": r.iterations,
        "started_ns": r.started_ns,
        "finished_ns": r.finished_ns,
        "duration_s": r.finished_ns.saturating_sub(r.started_ns) as f64 * 1e-9,
        "max_diameter_mm": r.max_diameter_mm,
        "sweep": r.sweep.iter().map(|s| json!({"position_mm": s.position_mm, "ellipse_minor_mm": s.ellipse_minor_mm})).collect::<Vec<_>>(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_reads_by_name() {
        let r = v1::ExamReport {
            exam_id: "EX-1".into(),
            outcome: v1::ExamOutcome::Measured as i32,
            classification: v1::AortaClassification::AneurysmSmall as i32,
            started_ns: 1_000_000_000,
            finished_ns: 3_500_000_000,
            ..Default::default()
        };
        let j = exam_report(&r);
        assert_eq!((j["outcome"].as_str(), j["classification"].as_str()), (Some("measured"), Some("AneurysmSmall")));
        assert!((j["duration_s"].as_f64().unwrap() - 2.5).abs() < 1e-12);
    }
}
