//! The imaging depth policy: the scanner settings the planner commands on `us/settings`
//! (DESIGN §10), as a sonographer sets them.
//!
//! A sonographer starts an abdominal exam deep (the whole section, to find the aorta), then,
//! once the aorta is found, adjusts the depth so that it sits in the middle of the image with the
//! vertebral body below it, and puts the transmit focus at the aorta. The thesis' Table 4 reports
//! how far the aorta's centre ended from the image centre (requirement < 25 mm); with a fixed
//! depth that distance is set by the patient's anatomy, not by the robot.
//!
//! * At the start of each exam: [`ImagingSettings::start_depth_mm`] and its focus, so a previous
//!   exam's setting never carries over.
//! * After a detection, outside the final measurement: when the aorta's centre lies more than
//!   [`ImagingSettings::retarget_mm`] above or below the image centre, the new depth moves the
//!   image centre onto it. In a fan scan-converted into a fixed-size image the image centre lies
//!   at a fixed fraction of the imaging depth plus a constant (`(R + D)·sin(θ/2)·H/W − (R −
//!   R·cos(θ/2))` for array radius R, sector θ, image W × H px and a width-limited pixel size:
//!   ½ for the 60°, 512 × 512 default), [`ImagingSettings::centre_per_depth`], so
//!   `ΔD = offset_y / centre_per_depth`. The depth is bounded to
//!   [`ImagingSettings::min_depth_mm`, `max_depth_mm`]. The first centring acts on one detected
//!   frame (the rest of that observation is then taken at the new depth); later ones on the
//!   median of [`ImagingSettings::frames`] consecutive detections. The band is the hysteresis:
//!   after a change the aorta is within a few mm of the centre, well inside it, so breathing and
//!   pulsation do not make the depth hunt.
//! * **Acknowledgement**: every measurement carries the `settings_seq` of the frame it was made
//!   on. From a request until a frame acknowledges it, measurements are withheld from the exam
//!   (their offsets are relative to an image centre that is moving); afterwards only frames with
//!   the acknowledged settings count. A scanner that does not acknowledge within
//!   [`ImagingSettings::ack_timeout_s`] of imaging (from the first frame after the request: the
//!   simulation renders frames only while the exam wants them) — one that does not take
//!   `us/settings`, refused the request, or did not get it (a link cut, a restarted scanner) —
//!   leaves the depth to the scanner, and the exam says so. Frames are then used as they come,
//!   and the request goes out again every [`ImagingSettings::ack_retry_s`]: the first frame that
//!   acknowledges it (a late delivery counts too) gives the depth back to the planner, and the
//!   exam says that as well.
//!
//! Pure: time comes in as an argument, requests go out as values.

use serde::{Deserialize, Serialize};

use crate::PlannerError;

/// How the planner sets the scanner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImagingSettings {
    /// Command the scanner at all (false: its own settings, every frame used as it comes).
    pub enabled: bool,
    /// Imaging depth at the start of each exam, while searching, mm: deep enough that the image
    /// centre (half the depth) lies near the deepest aortas of the population and the fan shows
    /// the whole section down to the spine.
    pub start_depth_mm: f64,
    /// Transmit focus at the start, mm.
    pub start_focal_depth_mm: f64,
    /// Shallowest depth the policy sets, mm: perception is trained on 90–300 mm images
    /// (`aorta_perception::randomise::ScannerDomain`), and the fan must still show the tissue
    /// around the aorta.
    pub min_depth_mm: f64,
    /// Deepest depth the policy sets, mm: a convex abdominal probe's deepest preset (the aorta of
    /// a BMI-45 patient lies 150–180 mm deep, and the image centre sits at half the depth).
    pub max_depth_mm: f64,
    /// Receive gain, dB.
    pub gain_db: f64,
    /// Centre frequency, MHz.
    pub frequency_mhz: f64,
    /// How far the image centre moves down per mm of imaging depth (see the module text).
    pub centre_per_depth: f64,
    /// Re-centre when the aorta's centre is farther than this above or below the image centre, mm.
    pub retarget_mm: f64,
    /// Consecutive detections whose median offset a re-centring uses (the first centring: one).
    pub frames: usize,
    /// A request not acknowledged within this time of frames arriving leaves the depth to the
    /// scanner, s (a pause in the frames longer than this restarts the clock).
    pub ack_timeout_s: f64,
    /// While the depth is left to the scanner, the unacknowledged request is sent again this
    /// often, s.
    pub ack_retry_s: f64,
}

impl Default for ImagingSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            start_depth_mm: 200.0,
            start_focal_depth_mm: 100.0,
            min_depth_mm: 90.0,
            max_depth_mm: 300.0,
            gain_db: 0.0,
            frequency_mhz: 3.5,
            centre_per_depth: 0.5,
            retarget_mm: 10.0,
            frames: 3,
            ack_timeout_s: 1.0,
            ack_retry_s: 2.0,
        }
    }
}

impl ImagingSettings {
    /// Checks every setting; errors name it (`imaging.<field>`) and its range.
    pub fn validate(&self) -> Result<(), PlannerError> {
        let check = |field: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(PlannerError::Settings(format!("{field} = {v} is outside [{lo}, {hi}]")))
            }
        };
        check("imaging.min_depth_mm", self.min_depth_mm, 30.0, 300.0)?;
        check("imaging.max_depth_mm", self.max_depth_mm, self.min_depth_mm, 300.0)?;
        check("imaging.start_depth_mm", self.start_depth_mm, self.min_depth_mm, self.max_depth_mm)?;
        check("imaging.start_focal_depth_mm", self.start_focal_depth_mm, 10.0, self.start_depth_mm)?;
        check("imaging.gain_db", self.gain_db, -40.0, 40.0)?;
        check("imaging.frequency_mhz", self.frequency_mhz, 1.0, 8.0)?;
        check("imaging.centre_per_depth", self.centre_per_depth, 0.1, 1.0)?;
        check("imaging.retarget_mm", self.retarget_mm, 1.0, 50.0)?;
        check("imaging.frames", self.frames as f64, 1.0, 30.0)?;
        check("imaging.ack_timeout_s", self.ack_timeout_s, 0.05, 10.0)?;
        check("imaging.ack_retry_s", self.ack_retry_s, 0.1, 60.0)
    }
}

/// Scanner settings to send on `us/settings`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScannerRequest {
    /// Request number (> 0), echoed by the frames acquired with it.
    pub seq: u64,
    /// Imaging depth, mm.
    pub depth_mm: f64,
    /// Transmit focal depth, mm.
    pub focal_depth_mm: f64,
    /// Receive gain, dB.
    pub gain_db: f64,
    /// Centre frequency, MHz.
    pub frequency_mhz: f64,
}

/// What the policy reads from one measured frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameGeometry {
    /// The frame's acknowledged settings (`AortaMeasurement.settings_seq`; 0: the scanner's own).
    pub settings_seq: u64,
    /// An aorta was detected.
    pub detected: bool,
    /// Aorta centre below the image centre, mm (the measurement's `offset_mm.y`).
    pub offset_y_mm: f64,
    /// Aorta centre below the image's top edge, mm (`center_mm.y`): its depth, within the few mm
    /// a convex array's face curves above its centre.
    pub aorta_depth_mm: f64,
}

/// What one [`DepthPolicy::tick`] gives back.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImagingStep {
    /// Per frame, whether the exam may use it (taken with the acknowledged settings).
    pub trusted: Vec<bool>,
    /// Settings to send now.
    pub request: Option<ScannerRequest>,
    /// Something the exam's record should say (the scanner did not acknowledge, or did at last).
    pub note: Option<String>,
}

/// The policy's state across exams (request numbers keep increasing).
#[derive(Clone, Debug)]
pub struct DepthPolicy {
    settings: ImagingSettings,
    last_seq: u64,
    /// The acknowledged settings.
    current: Option<ScannerRequest>,
    /// Sent, not yet acknowledged: the request and since when frames without its
    /// acknowledgement arrive, s.
    pending: Option<(ScannerRequest, Option<f64>)>,
    /// When frames last arrived, s.
    last_frames_s: Option<f64>,
    /// To send at the next tick.
    outbox: Option<ScannerRequest>,
    /// The scanner did not acknowledge: frames are used as they come until it does.
    uncontrolled: bool,
    /// While uncontrolled, the request sent again until acknowledged and when it last went out, s
    /// (`None` when disabled).
    unacknowledged: Option<(ScannerRequest, f64)>,
    /// Centred at least once in this exam.
    centred: bool,
    /// Offsets and depths of the consecutive trusted detections since the last change, mm.
    recent: Vec<(f64, f64)>,
    withheld: u64,
}

impl DepthPolicy {
    /// A policy with `settings` (checked by the caller's settings validation).
    pub fn new(settings: ImagingSettings) -> DepthPolicy {
        DepthPolicy {
            settings,
            last_seq: 0,
            current: None,
            pending: None,
            last_frames_s: None,
            outbox: None,
            uncontrolled: false,
            unacknowledged: None,
            centred: false,
            recent: Vec::new(),
            withheld: 0,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &ImagingSettings {
        &self.settings
    }

    /// Whether the planner sets the imaging depth now (false: disabled, or left to a scanner
    /// that has not acknowledged), so that where the aorta lies above or below the image centre
    /// is the planner's doing.
    pub fn controls_depth(&self) -> bool {
        !self.uncontrolled
    }

    /// The acknowledged imaging depth, mm (`None`: none acknowledged in this exam yet).
    pub fn depth_mm(&self) -> Option<f64> {
        self.current.map(|c| c.depth_mm)
    }

    /// Measurements withheld from the exam because their frame had not the requested settings.
    pub fn withheld(&self) -> u64 {
        self.withheld
    }

    /// A new exam: the start settings go out at the next tick (nothing when disabled).
    pub fn begin(&mut self) {
        self.current = None;
        self.pending = None;
        self.uncontrolled = !self.settings.enabled;
        self.unacknowledged = None;
        self.centred = false;
        self.recent.clear();
        if self.settings.enabled {
            let s = &self.settings;
            let (depth_mm, focal_depth_mm) = (s.start_depth_mm, s.start_focal_depth_mm);
            self.outbox = Some(self.request(depth_mm, focal_depth_mm));
        }
    }

    fn request(&mut self, depth_mm: f64, focal_depth_mm: f64) -> ScannerRequest {
        self.last_seq += 1;
        let s = &self.settings;
        ScannerRequest {
            seq: self.last_seq,
            depth_mm,
            focal_depth_mm,
            gain_db: s.gain_db,
            frequency_mhz: s.frequency_mhz,
        }
    }

    /// One instant: the frames measured since the last tick; `adjust` says whether the depth may
    /// change now (not during the final measurement, nor outside an exam).
    pub fn tick(&mut self, now_s: f64, frames: &[FrameGeometry], adjust: bool) -> ImagingStep {
        let mut step = ImagingStep { trusted: Vec::with_capacity(frames.len()), ..ImagingStep::default() };
        if let Some(r) = self.outbox.take() {
            self.pending = Some((r, None));
            step.request = Some(r);
        }
        // Frames that stopped for longer than the timeout (a link cut, a paused exam) restart
        // its clock: the request may still be on its way.
        let resumed = !frames.is_empty() && self.last_frames_s.is_some_and(|t| now_s - t > self.settings.ack_timeout_s);
        if !frames.is_empty() {
            self.last_frames_s = Some(now_s);
        }
        if let Some((_, since)) = &mut self.pending
            && resumed
        {
            *since = None;
        }
        if let Some((r, since)) = &mut self.pending
            && !frames.is_empty()
            && !frames.iter().any(|f| f.settings_seq == r.seq)
            && now_s - *since.get_or_insert(now_s) > self.settings.ack_timeout_s
        {
            let r = *r;
            self.pending = None;
            self.uncontrolled = true;
            self.unacknowledged = Some((r, now_s));
            step.note = Some(format!(
                "the scanner did not acknowledge imaging depth {:.0} mm within {:.1} s: depth left to the scanner \
                 until it does (asking again every {:.1} s)",
                r.depth_mm, self.settings.ack_timeout_s, self.settings.ack_retry_s
            ));
        } else if let Some((r, sent_s)) = &mut self.unacknowledged
            && now_s - *sent_s >= self.settings.ack_retry_s
        {
            *sent_s = now_s;
            step.request = Some(*r);
        }
        for f in frames {
            let trusted = self.trust(f, &mut step.note);
            step.trusted.push(trusted);
            if !trusted {
                self.withheld += 1;
                continue;
            }
            if self.uncontrolled || !adjust || self.pending.is_some() {
                continue;
            }
            if !f.detected {
                self.recent.clear();
                continue;
            }
            self.recent.push((f.offset_y_mm, f.aorta_depth_mm));
            if self.recent.len() > self.settings.frames {
                self.recent.remove(0);
            }
            if let Some(r) = self.recentre() {
                self.pending = Some((r, None));
                step.request = Some(r);
            }
        }
        step
    }

    /// Whether a frame was taken with the acknowledged settings (acknowledging a pending request,
    /// or the one left unacknowledged: then `note` says the depth is the planner's again).
    fn trust(&mut self, f: &FrameGeometry, note: &mut Option<String>) -> bool {
        if self.uncontrolled {
            if let Some((r, _)) = self.unacknowledged
                && f.settings_seq == r.seq
            {
                self.current = Some(r);
                self.uncontrolled = false;
                self.unacknowledged = None;
                self.recent.clear();
                *note = Some(format!(
                    "the scanner acknowledged imaging depth {:.0} mm: the planner sets the depth again",
                    r.depth_mm
                ));
            }
            return true;
        }
        if let Some((r, _)) = self.pending
            && f.settings_seq == r.seq
        {
            self.current = Some(r);
            self.pending = None;
            self.recent.clear();
        }
        self.pending.is_none() && self.current.is_some_and(|c| c.seq == f.settings_seq)
    }

    /// A new depth when the recent detections say the aorta is out of the central band.
    fn recentre(&mut self) -> Option<ScannerRequest> {
        let s = &self.settings;
        let needed = if self.centred { s.frames } else { 1 };
        if self.recent.len() < needed {
            return None;
        }
        let window = &self.recent[self.recent.len() - needed..];
        let offset_y = median(window.iter().map(|w| w.0));
        let aorta_depth = median(window.iter().map(|w| w.1));
        if offset_y.abs() <= s.retarget_mm {
            self.centred = true;
            return None;
        }
        let current = self.current?;
        let depth = (current.depth_mm + offset_y / s.centre_per_depth).clamp(s.min_depth_mm, s.max_depth_mm);
        if (depth - current.depth_mm).abs() < 1.0 {
            // At a bound already: asking again would change nothing.
            self.centred = true;
            return None;
        }
        let focus = aorta_depth.clamp(10.0, depth);
        self.centred = true;
        self.recent.clear();
        Some(self.request(depth.round(), focus.round()))
    }
}

fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => 0.0,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A scanner whose image centre lies at `depth/2 + 18.3` mm (the default 60° fan, 512² px)
    /// imaging an aorta `aorta_mm` below the probe.
    fn frame(seq: u64, depth_mm: f64, aorta_mm: f64) -> FrameGeometry {
        FrameGeometry {
            settings_seq: seq,
            detected: true,
            offset_y_mm: aorta_mm - (depth_mm / 2.0 + 18.3),
            aorta_depth_mm: aorta_mm + 6.7,
        }
    }

    /// A policy started at a 160 mm image focused at 80 mm (the figures below assume it).
    fn started() -> (DepthPolicy, ScannerRequest) {
        let settings = ImagingSettings { start_depth_mm: 160.0, start_focal_depth_mm: 80.0, ..Default::default() };
        let mut p = DepthPolicy::new(settings);
        p.begin();
        let first = p.tick(0.0, &[], true).request.expect("the start settings");
        (p, first)
    }

    #[test]
    fn starts_deep_then_centres_the_aorta_after_the_acknowledgement() {
        let (mut p, start) = started();
        assert_eq!((start.depth_mm, start.focal_depth_mm, start.seq), (160.0, 80.0, 1));
        // Frames from before the request: withheld.
        let step = p.tick(0.03, &[frame(0, 160.0, 60.0)], true);
        assert_eq!(step.trusted, [false]);
        // The first acknowledged detection: 38 mm above the centre of a 160 mm image.
        let step = p.tick(0.06, &[frame(1, 160.0, 60.0)], true);
        assert_eq!(step.trusted, [true]);
        let r = step.request.expect("re-centred");
        assert_eq!(r.seq, 2);
        assert_eq!(r.depth_mm, 90.0, "bounded below by min_depth_mm");
        assert!((r.focal_depth_mm - 67.0).abs() <= 1.0, "focus at the aorta: {r:?}");
        // Until a frame acknowledges it, frames are withheld; then trusted and left alone.
        assert_eq!(p.tick(0.09, &[frame(1, 160.0, 60.0)], true).trusted, [false]);
        let settled = p.tick(0.12, &[frame(2, 90.0, 60.0), frame(2, 90.0, 62.0)], true);
        assert_eq!(settled.trusted, [true, true]);
        assert!(settled.request.is_none(), "at the bound: no request that changes nothing");
        assert_eq!(p.depth_mm(), Some(90.0));
        assert_eq!(p.withheld(), 2);
    }

    #[test]
    fn a_pause_in_the_frames_restarts_the_acknowledgement_clock() {
        let (mut p, _) = started();
        // Frames without the acknowledgement for 0.5 s, then none for 3 s (the link cut).
        p.tick(10.0, &[frame(0, 160.0, 60.0)], true);
        p.tick(10.5, &[frame(0, 160.0, 60.0)], true);
        let after = p.tick(13.5, &[frame(0, 160.0, 60.0)], true);
        assert!(after.note.is_none(), "only 0.5 s of frames so far: {after:?}");
        assert!(p.tick(14.3, &[frame(0, 160.0, 60.0)], true).note.is_none());
        assert!(p.controls_depth());
        let late = p.tick(14.6, &[frame(0, 160.0, 60.0)], true);
        assert!(late.note.as_deref().is_some_and(|n| n.contains("did not acknowledge")), "{late:?}");
    }

    #[test]
    fn hysteresis_keeps_the_depth_while_breathing_moves_the_aorta() {
        let (mut p, _) = started();
        p.tick(0.03, &[frame(1, 160.0, 100.0)], true);
        // A deep aorta (100 mm): centred at 163 mm → the 160 mm start is within the band.
        for k in 0..60 {
            let wobble = 6.0 * (f64::from(k) * 0.7).sin();
            let step = p.tick(0.1 + f64::from(k) * 0.03, &[frame(1, 160.0, 100.0 + wobble)], true);
            assert!(step.request.is_none(), "no hunting at k = {k}");
        }
        // The aorta moves 20 mm deeper (the sweep): the median of three frames re-centres.
        let step = p.tick(2.0, &[frame(1, 160.0, 120.0)], true);
        assert!(step.request.is_none(), "one frame is not enough once centred");
        let r = p.tick(2.03, &[frame(1, 160.0, 120.0)], true).request.expect("re-centred");
        assert_eq!(r.depth_mm, 203.0, "160 + 2 × 21.7");
        // Not while measuring.
        let (mut q, _) = started();
        assert!(q.tick(0.03, &[frame(1, 160.0, 50.0)], false).request.is_none());
    }

    #[test]
    fn a_scanner_that_never_acknowledges_is_left_alone_and_the_exam_says_so() {
        let (mut p, _) = started();
        // No frames (the probe is still approaching): no timeout however long.
        assert!(p.tick(30.0, &[], true).note.is_none());
        assert_eq!(p.tick(30.5, &[frame(0, 160.0, 60.0)], true).trusted, [false]);
        assert!(p.tick(31.2, &[frame(0, 160.0, 60.0)], true).note.is_none(), "0.7 s of frames");
        let step = p.tick(31.6, &[frame(0, 160.0, 60.0)], true);
        assert!(step.note.as_deref().is_some_and(|n| n.contains("did not acknowledge")), "{step:?}");
        assert_eq!(step.trusted, [true], "frames are used as they come");
        assert!(p.tick(31.7, &[frame(0, 160.0, 60.0)], true).request.is_none());
        // Asked again every ack_retry_s; a frame that acknowledges gives the depth back.
        assert!(!p.controls_depth());
        let again = p.tick(33.6, &[frame(0, 160.0, 60.0)], true).request.expect("asked again");
        assert_eq!((again.seq, again.depth_mm), (1, 160.0), "the same request");
        assert!(p.tick(34.0, &[frame(0, 160.0, 60.0)], true).request.is_none(), "not before another 2 s");
        let back = p.tick(34.1, &[frame(1, 160.0, 60.0)], true);
        assert!(back.note.as_deref().is_some_and(|n| n.contains("sets the depth again")), "{back:?}");
        assert!(p.controls_depth());
        assert_eq!(p.depth_mm(), Some(160.0));
        assert_eq!(back.trusted, [true]);
        assert_eq!(back.request.map(|r| r.depth_mm), Some(90.0), "and it centres the aorta at once");
        // The next exam tries again, with a new request number.
        p.begin();
        assert_eq!(p.tick(40.0, &[], true).request.map(|r| r.seq), Some(3));
        // Disabled: nothing is sent and every frame counts.
        let mut off = DepthPolicy::new(ImagingSettings { enabled: false, ..ImagingSettings::default() });
        off.begin();
        let step = off.tick(0.0, &[frame(0, 160.0, 60.0)], true);
        assert_eq!((step.request, step.trusted), (None, vec![true]));
    }

    #[test]
    fn settings_are_checked_by_name() {
        ImagingSettings::default().validate().unwrap();
        let bad = ImagingSettings { min_depth_mm: 250.0, max_depth_mm: 240.0, ..ImagingSettings::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("imaging.max_depth_mm"));
        let bad = ImagingSettings { start_focal_depth_mm: 400.0, ..ImagingSettings::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("imaging.start_focal_depth_mm"));
    }

    proptest! {
        /// Wherever the aorta is, at most two re-centrings bring it within the band (or the
        /// depth to a bound), and the depth and focus stay within their limits.
        #[test]
        fn centring_converges_within_bounds(aorta_mm in 30.0f64..140.0) {
            let s = ImagingSettings::default();
            let (mut p, start) = started();
            let (mut seq, mut depth) = (start.seq, start.depth_mm);
            let mut requests = 0;
            for k in 0..40 {
                let t = f64::from(k) * 0.05;
                if let Some(r) = p.tick(t, &[frame(seq, depth, aorta_mm)], true).request {
                    prop_assert!(r.depth_mm >= s.min_depth_mm && r.depth_mm <= s.max_depth_mm);
                    prop_assert!(r.focal_depth_mm >= 10.0 && r.focal_depth_mm <= r.depth_mm);
                    (seq, depth) = (r.seq, r.depth_mm);
                    requests += 1;
                }
            }
            prop_assert!(requests <= 2, "{} requests", requests);
            let off = frame(seq, depth, aorta_mm).offset_y_mm;
            let at_bound = depth == s.min_depth_mm || depth == s.max_depth_mm;
            prop_assert!(off.abs() <= s.retarget_mm || at_bound, "offset {} at depth {}", off, depth);
        }
    }
}
