//! The tissue model: what the ultrasound beam meets at each point.
//!
//! A [`Scene`] is one instant of one patient under one probe: the probe's indentation of the
//! abdominal wall (from force and stiffness), breathing lift, aortic pulsation, IVC compression,
//! bowel loops moved by peristalsis and pushed aside by graded compression ([`TissueState`]),
//! and the courses of the aorta, its bifurcation and branches are all resolved into per-scene
//! tables and bounding boxes when the scene is built, so evaluating a point is cheap. [`Phantom`] is a homogeneous medium for calibrating the image formation.
//!
//! Echogenicities are linear amplitudes relative to skin (0 dB); specular terms are coherent
//! reflections scaled by the angle between the beam and the interface normal.

use crate::patient::{BowelContent, Patient};
use crate::probe::{ProbePose, ScannerSettings, V3};
use crate::rng::{floor, floor_i32, hash3};

/// Ground-truth class of a point (the label image of a frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Label {
    /// Outside the fan, or air above the skin.
    Outside = 0,
    /// Skin.
    Skin = 1,
    /// Subcutaneous fat.
    Fat = 2,
    /// Abdominal wall muscle.
    Muscle = 3,
    /// Abdominal cavity (bowel, mesentery) and retroperitoneal soft tissue.
    Cavity = 4,
    /// Aortic wall.
    AortaWall = 5,
    /// Aortic lumen (blood). Mural thrombus is [`Label::Thrombus`].
    AortaLumen = 6,
    /// Inferior vena cava (lumen and wall).
    Ivc = 7,
    /// Vertebral body.
    Spine = 8,
    /// Bowel gas (the contents of a gas-filled loop).
    Gas = 9,
    /// Homogeneous phantom material.
    Phantom = 10,
    /// Superior mesenteric artery (lumen and wall).
    Sma = 11,
    /// Coeliac trunk and its hepatic and splenic branches.
    Coeliac = 12,
    /// Renal artery (left or right).
    RenalArtery = 13,
    /// Left renal vein.
    RenalVein = 14,
    /// Common iliac artery (left or right), below the bifurcation.
    Iliac = 15,
    /// Liver (left lobe).
    Liver = 16,
    /// Psoas muscle.
    Psoas = 17,
    /// Diaphragmatic crus.
    Crus = 18,
    /// Mesenteric fat around the SMA.
    MesentericFat = 19,
    /// Bowel wall.
    BowelWall = 20,
    /// Bowel contents other than gas (fluid).
    BowelContent = 21,
    /// Calcified plaque in the aortic wall.
    Plaque = 22,
    /// Mural thrombus inside the aortic wall.
    Thrombus = 23,
}

impl Label {
    /// Whether the label is part of the aorta (lumen, wall, thrombus, plaque): the
    /// segmentation target. Iliacs, SMA and IVC are not.
    pub fn is_aorta(self) -> bool {
        matches!(self, Label::AortaLumen | Label::AortaWall | Label::Thrombus | Label::Plaque)
    }

    /// Whether the stored value `v` is an aorta label (see [`Label::is_aorta`]).
    pub fn is_aorta_value(v: u8) -> bool {
        [Label::AortaLumen, Label::AortaWall, Label::Thrombus, Label::Plaque].iter().any(|l| *l as u8 == v)
    }
}

/// What the beam meets at one point. The default is nothing: no echo, no attenuation, outside.
#[derive(Clone, Copy, Debug)]
pub struct TissueSample {
    /// Amplitude of the diffuse (speckle) backscatter.
    pub diffuse: f32,
    /// Amplitude of the coherent specular reflection.
    pub specular: f32,
    /// Attenuation, dB/cm/MHz.
    pub attenuation: f32,
    /// Reverberation injected here (bowel gas: the "dirty" shadow below it).
    pub reverb: f32,
    /// Ground truth.
    pub label: Label,
}

impl Default for TissueSample {
    fn default() -> Self {
        TissueSample { diffuse: 0.0, specular: 0.0, attenuation: 0.0, reverb: 0.0, label: Label::Outside }
    }
}

/// Anything the renderer can image.
pub trait Medium: Sync {
    /// Seed of the scatterers fixed in this medium.
    fn seed(&self) -> u64;
    /// Rest position (where the tissue at `p` sits without probe or breathing), for scatterers.
    fn rest(&self, p: V3) -> V3;
    /// The tissue at world position `p` (rest position `q`), seen by a beam travelling along
    /// unit vector `beam`. Soft tissue is looked up at `q`; rigid or pressurised structures
    /// (aorta, spine) and gas move as bodies, so they are looked up at `p`.
    fn eval(&self, p: V3, q: V3, beam: V3) -> TissueSample;
    /// Acoustic coupling between probe and skin in [0, 1] (0: probe in the air, black image).
    fn coupling(&self) -> f32;
}

/// Largest indentation the abdominal wall allows, mm (the tissue stiffens towards it).
const MAX_INDENTATION_MM: f64 = 45.0;

/// Probe indentation for contact force `force_n` on a wall of small-indentation stiffness
/// `k` N/mm: a stiffening spring `δ = δmax·(1 − exp(−F/(k·δmax)))`.
pub fn indentation_mm(stiffness_n_per_mm: f64, force_n: f64) -> f64 {
    let f = force_n.max(0.0);
    MAX_INDENTATION_MM * (1.0 - (-f / (stiffness_n_per_mm * MAX_INDENTATION_MM)).exp())
}

/// Contact force for indentation `depth_mm`, the inverse of [`indentation_mm`].
pub fn contact_force_n(stiffness_n_per_mm: f64, depth_mm: f64) -> f64 {
    let d = depth_mm.clamp(0.0, MAX_INDENTATION_MM * 0.999);
    -stiffness_n_per_mm * MAX_INDENTATION_MM * (1.0 - d / MAX_INDENTATION_MM).ln()
}

/// Force at which the IVC would be fully flat (it never goes below [`IVC_MIN_HEIGHT`]).
const IVC_COLLAPSE_FORCE_N: f64 = 25.0;
/// Smallest fraction of its height a compressed IVC keeps.
const IVC_MIN_HEIGHT: f64 = 0.2;

const INDENT_DECAY_MM: f64 = 35.0;
const INDENT_FOOTPRINT_MM: f64 = 45.0;
const BREATH_DECAY_MM: f64 = 45.0;

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Cheap smooth value noise in [0, 1] at `p / scale` (for tissue texture, not speckle).
fn value_noise(seed: u64, p: V3, scale: f64) -> f64 {
    let (x, y, z) = (p[0] / scale, p[1] / scale, p[2] / scale);
    let ((ix, cx), (iy, cy), (iz, cz)) = (floor_i32(x), floor_i32(y), floor_i32(z));
    let (fx, fy, fz) = (x - ix, y - iy, z - iz);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(fx), s(fy), s(fz));
    let h = |dx: i32, dy: i32, dz: i32| (hash3(seed, cx + dx, cy + dy, cz + dz) >> 40) as f64 / (1u64 << 24) as f64;
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = lerp(h(0, 0, 0), h(1, 0, 0), sx);
    let x10 = lerp(h(0, 1, 0), h(1, 1, 0), sx);
    let x01 = lerp(h(0, 0, 1), h(1, 0, 1), sx);
    let x11 = lerp(h(0, 1, 1), h(1, 1, 1), sx);
    lerp(lerp(x00, x10, sy), lerp(x01, x11, sy), sz)
}

fn specular(strength: f64, normal: V3, beam: V3) -> f32 {
    let c = dot(normal, beam).abs();
    (strength * c * c * c * c) as f32
}

/// Slow tissue responses carried from frame to frame: the bowel follows the probe force with a
/// first-order lag (sonographers' graded compression pushes gas aside over seconds). Pure: the
/// caller keeps the state and passes time in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TissueState {
    /// The force the bowel has settled to, N, and the time of that value, s; `None`: no history
    /// (the bowel is settled under whatever force a scene is built with, as before v2).
    bowel: Option<(f64, f64)>,
}

impl TissueState {
    /// A bowel settled under `force_n` at time `t_s` (e.g. 0 N before the probe touches).
    pub fn settled(force_n: f64, t_s: f64) -> TissueState {
        TissueState { bowel: Some((force_n.max(0.0), t_s)) }
    }

    /// The state at `t_s` after the probe force `force_n` has been applied since the last
    /// update (a zero-order hold): `F_b(t) = F + (F_b(t₀) − F)·exp(−(t − t₀)/τ)`, with τ the
    /// patient's `bowel_motion.compression_tau_s`. Without history the bowel starts settled at
    /// `force_n`; time never runs backwards (an earlier `t_s` changes nothing).
    pub fn advanced(&self, patient: &Patient, force_n: f64, t_s: f64) -> TissueState {
        let force = force_n.max(0.0);
        match self.bowel {
            None => TissueState::settled(force, t_s),
            Some((settled, t0)) => {
                let dt = (t_s - t0).max(0.0);
                let decay = (-dt / patient.bowel_motion.compression_tau_s).exp();
                TissueState { bowel: Some((force + (settled - force) * decay, t0.max(t_s))) }
            }
        }
    }

    /// The force the bowel has settled to, N (`force_n` without history).
    pub fn bowel_force_n(&self, force_n: f64) -> f64 {
        self.bowel.map_or(force_n.max(0.0), |(f, _)| f)
    }
}

/// A bowel loop now: a capsule from `a` to `b` (world positions, mm).
#[derive(Clone, Copy)]
struct Loop {
    a: V3,
    axis: V3,
    length: f64,
    radius: f64,
    wall: f64,
    gas: bool,
    lo: V3,
    hi: V3,
}

/// A straight vessel segment from `a` along unit `axis` for `length` mm, radius `radius`.
#[derive(Clone, Copy)]
struct Tube {
    a: V3,
    axis: V3,
    length: f64,
    radius: f64,
    label: Label,
}

impl Tube {
    fn between(a: V3, b: V3, radius: f64, label: Label) -> Tube {
        let d = sub(b, a);
        let length = norm(d).max(1e-9);
        Tube { a, axis: [d[0] / length, d[1] / length, d[2] / length], length, radius, label }
    }

    /// Distance of `p` from the segment's axis and the unit normal pointing to `p`.
    fn distance(&self, p: V3) -> (f64, V3) {
        let rel = sub(p, self.a);
        let t = dot(rel, self.axis).clamp(0.0, self.length);
        let c = [self.a[0] + t * self.axis[0], self.a[1] + t * self.axis[1], self.a[2] + t * self.axis[2]];
        let r = sub(p, c);
        let d = norm(r);
        (d, [r[0] / d.max(1e-9), r[1] / d.max(1e-9), r[2] / d.max(1e-9)])
    }
}

/// A calcified plaque resolved for lookup.
#[derive(Clone, Copy)]
struct PlaqueZone {
    y0: f64,
    y1: f64,
    angle: f64,
    half_arc: f64,
    thickness: f64,
}

/// Resolution of the per-scene tables along y, mm.
const TABLE_STEP_MM: f64 = 0.5;
/// How far below the bifurcation the table (iliacs, psoas, spine) reaches, mm.
const BELOW_BIFURCATION_MM: f64 = 180.0;
/// Iliac artery wall thickness as a fraction of its diameter.
const ILIAC_WALL_FRACTION: f64 = 0.15;
/// Length of a renal artery from the aorta towards the kidney, mm.
const RENAL_LENGTH_MM: f64 = 65.0;
/// Over this height below its origin the SMA leaves the aorta's anterior wall, mm.
const SMA_TAKEOFF_MM: f64 = 15.0;
/// The SMA ends (for imaging) this far above the bifurcation, mm.
const SMA_END_ABOVE_BIFURCATION_MM: f64 = 30.0;
/// The psoas arises at T12, this far above the bifurcation (L4), mm.
const PSOAS_ORIGIN_ABOVE_BIFURCATION_MM: f64 = 170.0;
/// The crura reach this far below the coeliac origin, mm.
const CRURA_BELOW_COELIAC_MM: f64 = 20.0;

/// Per-height entry of the scene table (aorta and the structures that follow it along y).
#[derive(Clone, Copy)]
struct AortaSlice {
    /// Centreline point now (displaced with the tissue, as a body).
    center: V3,
    /// Aorta outer radius now (pulse included); the iliacs' origin below the bifurcation.
    radius: f64,
    tangent: V3,
    /// Top of the vertebral body (z).
    spine_top: f64,
    /// Lateral offset of each iliac's centre from the centreline (0 at and above the
    /// bifurcation).
    iliac_dx: f64,
    /// SMA centre `[x, z]` now, when the SMA exists at this height (else NaN).
    sma: [f64; 2],
    /// Crura band thickness (0 where there are none).
    crus: f64,
    /// Psoas size scale (0 above its origin).
    psoas: f64,
    /// Liver thickness at this height (0 below its edge), rest frame.
    liver: f64,
}

impl AortaSlice {
    /// The part of `pw − centre` across the aorta's axis, and its length (the distance from
    /// the axis).
    fn radial(&self, pw: V3) -> (V3, f64) {
        let (c, t) = (self.center, self.tangent);
        let rel = sub(pw, c);
        let along = dot(rel, t);
        let radial = [rel[0] - along * t[0], rel[1] - along * t[1], rel[2] - along * t[2]];
        (radial, norm(radial))
    }
}

/// One patient at one instant under one probe.
pub struct Scene<'p> {
    patient: &'p Patient,
    seed: u64,
    skin: f64,
    fat_bottom: f64,
    wall_bottom: f64,
    coupling: f32,
    face: V3,
    beam_axis: V3,
    indentation: f64,
    lift: f64,
    pulse: f64,
    ivc_height_factor: f64,
    ivc_width_factor: f64,
    soft_attenuation: f32,
    bifurcation_y: f64,
    iliac_radius: f64,
    iliac_cos: f64,
    sma_radius: f64,
    fat_sheath: f64,
    bowel: Vec<Loop>,
    /// Renal arteries, left renal vein and coeliac trunk (with its split), with the y band
    /// outside which none of them exists.
    branches: Vec<Tube>,
    branch_y: [f64; 2],
    plaques: Vec<PlaqueZone>,
    plaque_max_mm: f64,
    wall_gain: f64,
    table: Vec<AortaSlice>,
    table_y0: f64,
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

impl<'p> Scene<'p> {
    /// The scene under `pose` pressed with `force_n` at time `t_s`, the bowel's compression
    /// taken from `tissue` advanced to `t_s` (a default `tissue`: no history, settled). The
    /// pose is the probe face where it meets the resting skin; the face then moves with the
    /// breathing wall and sinks by the indentation along its beam.
    pub fn new(
        patient: &'p Patient,
        pose: &ProbePose,
        force_n: f64,
        t_s: f64,
        settings: &ScannerSettings,
        tissue: &TissueState,
    ) -> Self {
        let layers = patient.layers();
        let indentation = indentation_mm(patient.stiffness_n_per_mm, force_n);
        let lift = patient.breathing.amplitude_mm * patient.breathing_phase(t_s);
        let squeeze = (1.0 - force_n.max(0.0) / IVC_COLLAPSE_FORCE_N).max(IVC_MIN_HEIGHT);
        let beam_axis = pose.axis(2);
        let height_above_skin = pose.position_mm[2];
        let coupling = if height_above_skin > 1.0 { 0.0 } else { ((force_n - 0.2) / 1.0).clamp(0.0, 1.0) as f32 };
        let b = &patient.branches;
        let mut scene = Scene {
            patient,
            seed: patient.seed,
            skin: layers.skin,
            fat_bottom: layers.skin + layers.fat,
            wall_bottom: layers.wall_mm(),
            coupling,
            face: pose.position_mm,
            beam_axis,
            indentation,
            lift,
            pulse: patient.pulse_factor(t_s),
            ivc_height_factor: squeeze,
            ivc_width_factor: 1.0 + 0.35 * (1.0 - squeeze),
            soft_attenuation: settings.attenuation_db_cm_mhz as f32,
            bifurcation_y: patient.bifurcation_y(),
            iliac_radius: 0.5 * b.iliac.diameter_mm,
            iliac_cos: b.iliac.divergence_deg.to_radians().cos(),
            sma_radius: 0.5 * b.sma.diameter_mm,
            fat_sheath: patient.organs.mesenteric_fat.thickness_mm,
            bowel: Vec::new(),
            branches: Vec::new(),
            branch_y: [0.0, 0.0],
            plaques: Vec::new(),
            plaque_max_mm: 0.0,
            wall_gain: patient.aorta.wall_echogenicity,
            table: Vec::new(),
            table_y0: 0.0,
        };
        scene.build_table();
        scene.build_branches();
        let bowel_force = tissue.advanced(patient, force_n, t_s).bowel_force_n(force_n);
        scene.build_bowel(pose, bowel_force, t_s);
        scene.plaques = patient
            .aorta
            .plaque
            .iter()
            .map(|p| PlaqueZone {
                y0: p.y_mm - 0.5 * p.length_mm,
                y1: p.y_mm + 0.5 * p.length_mm,
                angle: p.angle_deg.to_radians(),
                half_arc: 0.5 * p.arc_deg.to_radians(),
                thickness: p.thickness_mm,
            })
            .collect();
        scene.plaque_max_mm = scene.plaques.iter().map(|p| p.thickness).fold(0.0, f64::max);
        scene
    }

    /// Fills the table along y: the aorta (or the iliacs' origin) displaced as a body, the
    /// spine, the SMA's course, and the sizes of crura, psoas and liver.
    fn build_table(&mut self) {
        let patient = self.patient;
        let cl = &patient.aorta.centerline_mm;
        let bif = self.bifurcation_y;
        let (y0, y1) = (cl[0][1].min(bif - BELOW_BIFURCATION_MM), cl[cl.len() - 1][1]);
        let n = ((y1 - y0) / TABLE_STEP_MM).ceil() as usize + 1;
        let tan_div = patient.branches.iliac.divergence_deg.to_radians().tan();
        let (sma_top, sma_end) = (patient.sma_origin_y(), bif + SMA_END_ABOVE_BIFURCATION_MM);
        let takeoff = SMA_TAKEOFF_MM.min(patient.branches.sma.above_renal_mm);
        let rs = self.sma_radius;
        let coeliac = patient.coeliac_y();
        let crus_t = patient.organs.crura.thickness_mm;
        let psoas_top = bif + PSOAS_ORIGIN_ABOVE_BIFURCATION_MM;
        let liver = patient.organs.liver;
        let liver_edge = patient.liver_edge_y();
        self.table_y0 = y0;
        self.table = (0..n)
            .map(|k| {
                let y = (y0 + k as f64 * TABLE_STEP_MM).min(y1);
                let c = patient.aorta_center(y);
                let u = self.displacement(c);
                let rest_d = patient.aorta_diameter(y.max(bif));
                let center = add(c, u);
                let radius = 0.5 * rest_d * self.pulse;
                let sma = if y <= sma_top && y >= sma_end {
                    // Leaves the anterior wall at its origin, then runs caudally in front of
                    // the aorta at the aorto-mesenteric gap, drifting slightly to the right.
                    let s = sma_top - y;
                    let out = radius - 0.5 * rs + (patient.branches.sma.gap_mm + 1.5 * rs) * smoothstep(s / takeoff);
                    [center[0] - 0.08 * s, center[2] + out]
                } else {
                    [f64::NAN, f64::NAN]
                };
                let psoas =
                    if y < psoas_top { (0.25 + 0.75 * (psoas_top - y) / (psoas_top - bif)).min(1.2) } else { 0.0 };
                AortaSlice {
                    center,
                    radius,
                    tangent: patient.aorta_tangent(y),
                    spine_top: c[2] + u[2] - 0.5 * rest_d - patient.spine_offset_mm,
                    iliac_dx: if y < bif { tan_div * (bif - y) } else { 0.0 },
                    sma,
                    crus: crus_t * smoothstep((y - (coeliac - CRURA_BELOW_COELIAC_MM)) / 20.0),
                    psoas,
                    liver: liver.thickness_mm * smoothstep((y - liver_edge) / 30.0),
                }
            })
            .collect();
    }

    /// The renal arteries, the left renal vein and the coeliac trunk as straight tubes.
    fn build_branches(&mut self) {
        let patient = self.patient;
        let b = &patient.branches;
        let at = |scene: &Scene<'_>, y: f64, dx: f64, dz: f64| {
            let c = patient.aorta_center(y);
            let p = [c[0] + dx, y, c[2] + dz];
            add(p, scene.displacement(p))
        };
        let yr = patient.renal_y();
        let ra = 0.5 * patient.aorta_diameter(yr);
        let phi = b.renal.posterior_deg.to_radians();
        let (rr, l) = (0.5 * b.renal.diameter_mm, RENAL_LENGTH_MM);
        let mut tubes = Vec::new();
        for side in [1.0, -1.0] {
            tubes.push(Tube::between(
                at(self, yr, side * (ra - 1.0), 0.0),
                at(self, yr, side * (ra + l * phi.cos()), -l * phi.sin()),
                rr,
                Label::RenalArtery,
            ));
        }
        // The LRV: from the left kidney's hilum, in front of the left renal artery, through
        // the aorto-mesenteric gap (flattened there), into the IVC.
        let rv = 0.5 * b.left_renal_vein.diameter_mm;
        let gap = b.sma.gap_mm;
        let squeezed = rv.min(0.5 * gap - 0.5);
        let mid_z = ra + 0.5 * gap;
        let ivc = patient.ivc.offset_mm;
        let hilum = at(self, yr, ra + 70.0, 4.0);
        let lateral = at(self, yr, ra + rv + 4.0, mid_z);
        let crossing = at(self, yr, -0.08 * b.sma.above_renal_mm, mid_z);
        let ivc_c = at(self, yr, ivc[0], ivc[1]);
        tubes.push(Tube::between(hilum, lateral, rv, Label::RenalVein));
        tubes.push(Tube::between(lateral, crossing, squeezed, Label::RenalVein));
        tubes.push(Tube::between(crossing, ivc_c, squeezed.max(0.8 * rv), Label::RenalVein));
        // Coeliac trunk: anteriorly and a little cranially, then the hepatic artery to the
        // patient's right and the splenic artery to the left (the "seagull").
        let yc = patient.coeliac_y();
        let rc_a = 0.5 * patient.aorta_diameter(yc);
        let rc = 0.5 * b.coeliac.diameter_mm;
        let lc = b.coeliac.length_mm;
        let root = at(self, yc, 0.0, rc_a - 1.0);
        let split = at(self, yc + 0.3 * lc, 0.0, rc_a + lc);
        tubes.push(Tube::between(root, split, rc, Label::Coeliac));
        tubes.push(Tube::between(split, add(split, [-35.0, 4.0, -6.0]), 0.75 * rc, Label::Coeliac));
        tubes.push(Tube::between(split, add(split, [40.0, 6.0, -10.0]), 0.75 * rc, Label::Coeliac));
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for t in &tubes {
            let e = [t.a[1], t.a[1] + t.length * t.axis[1]];
            lo = lo.min(e[0].min(e[1]) - t.radius);
            hi = hi.max(e[0].max(e[1]) + t.radius);
        }
        self.branch_y = [lo, hi];
        self.branches = tubes;
    }

    /// Bowel loops now: peristalsis along each loop's axis, pushed sideways out of the probe's
    /// path and squeezed by the force they have settled to, riding on the tissue displacement.
    fn build_bowel(&mut self, pose: &ProbePose, bowel_force_n: f64, t_s: f64) {
        let patient = self.patient;
        let m = &patient.bowel_motion;
        let settled = indentation_mm(patient.stiffness_n_per_mm, bowel_force_n);
        self.bowel = patient
            .bowel
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let (s, c) = g.direction_deg.to_radians().sin_cos();
                let axis = [c, s, 0.0];
                let phase = (crate::rng::hash3(self.seed ^ 0xB0E7, i as i32, 0, 0) >> 40) as f64 / (1u64 << 24) as f64;
                let wave = (std::f64::consts::TAU * (t_s / m.peristalsis_period_s + phase)).sin();
                let rel = sub(g.center_mm, pose.position_mm);
                let lateral = [rel[0], rel[1], 0.0];
                let rho = norm(lateral).max(1e-6);
                let push = m.push_per_indentation * settled * (-(rho * rho) / (2.0 * 30.0 * 30.0)).exp();
                let dir = if rho > 1e-3 { [lateral[0] / rho, lateral[1] / rho, 0.0] } else { [1.0, 0.0, 0.0] };
                let moved = [
                    g.center_mm[0] + push * dir[0] + m.peristalsis_mm * wave * axis[0],
                    g.center_mm[1] + push * dir[1] + m.peristalsis_mm * wave * axis[1],
                    g.center_mm[2],
                ];
                let center = add(moved, self.displacement(moved));
                let radius = g.radius_mm * (1.0 - 0.4 * settled / MAX_INDENTATION_MM);
                let h = 0.5 * g.length_mm;
                let a = [center[0] - h * axis[0], center[1] - h * axis[1], center[2]];
                let e = [h * axis[0].abs() + radius, h * axis[1].abs() + radius, radius];
                Loop {
                    a,
                    axis,
                    length: g.length_mm,
                    radius,
                    wall: g.wall_mm,
                    gas: g.content == BowelContent::Gas,
                    lo: [center[0] - e[0], center[1] - e[1], center[2] - e[2]],
                    hi: [center[0] + e[0], center[1] + e[1], center[2] + e[2]],
                }
            })
            .collect();
    }

    /// Centre of bowel loop `i` now (peristalsis, compression and breathing included), mm:
    /// for tests and tools that follow a loop.
    pub fn bowel_center(&self, i: usize) -> Option<V3> {
        self.bowel.get(i).map(|b| {
            let h = 0.5 * b.length;
            [b.a[0] + h * b.axis[0], b.a[1] + h * b.axis[1], b.a[2] + h * b.axis[2]]
        })
    }

    /// The probe face in the patient frame after indentation and breathing.
    pub fn face_position(&self) -> V3 {
        let b = self.beam_axis;
        [
            self.face[0] + self.indentation * b[0],
            self.face[1] + self.indentation * b[1],
            self.face[2] + self.indentation * b[2] + self.lift,
        ]
    }

    /// Indentation of the wall under the probe, mm.
    pub fn indentation_mm(&self) -> f64 {
        self.indentation
    }

    /// Aorta outer radius at height `y` now (pulse included), mm.
    pub fn aorta_radius(&self, y: f64) -> f64 {
        0.5 * self.patient.aorta_diameter(y) * self.pulse
    }

    /// The table entry for height `y` (linear interpolation).
    fn slice(&self, y: f64) -> AortaSlice {
        let f = ((y - self.table_y0) / TABLE_STEP_MM).clamp(0.0, (self.table.len() - 1) as f64);
        let k = (floor(f) as usize).min(self.table.len().saturating_sub(2));
        let t = f - k as f64;
        let (a, b) = (self.table[k], self.table[(k + 1).min(self.table.len() - 1)]);
        let lerp = |x: f64, y: f64| x + (y - x) * t;
        let near = if t < 0.5 { a } else { b };
        AortaSlice {
            center: [lerp(a.center[0], b.center[0]), lerp(a.center[1], b.center[1]), lerp(a.center[2], b.center[2])],
            radius: lerp(a.radius, b.radius),
            tangent: near.tangent,
            spine_top: lerp(a.spine_top, b.spine_top),
            iliac_dx: lerp(a.iliac_dx, b.iliac_dx),
            // NaN where either neighbour lacks the SMA: its ends are cut at table resolution.
            sma: [lerp(a.sma[0], b.sma[0]), lerp(a.sma[1], b.sma[1])],
            crus: lerp(a.crus, b.crus),
            psoas: lerp(a.psoas, b.psoas),
            liver: lerp(a.liver, b.liver),
        }
    }

    /// Displacement of the tissue that rests at `q` (indentation along the beam, breathing lift).
    pub fn displacement(&self, q: V3) -> V3 {
        let depth = (-q[2]).max(0.0);
        let rel = sub(q, self.face);
        let rho2 = rel[0] * rel[0] + rel[1] * rel[1];
        // One exponential for both factors (depth decay × footprint): this runs twice per sample.
        let w_indent = (-(depth / INDENT_DECAY_MM + rho2 / (2.0 * INDENT_FOOTPRINT_MM * INDENT_FOOTPRINT_MM))).exp();
        let w_breath = (-depth / BREATH_DECAY_MM).exp();
        let b = self.beam_axis;
        let d = self.indentation * w_indent;
        [d * b[0], d * b[1], d * b[2] + self.lift * w_breath]
    }
}

impl Medium for Scene<'_> {
    fn seed(&self) -> u64 {
        self.seed
    }

    fn coupling(&self) -> f32 {
        self.coupling
    }

    fn rest(&self, p: V3) -> V3 {
        // One fixed-point step of q = p − u(q) is accurate to O(|∇u|²) for these smooth fields.
        let u0 = self.displacement(p);
        let q0 = sub(p, u0);
        let u1 = self.displacement(q0);
        sub(p, u1)
    }

    fn eval(&self, pw: V3, q: V3, beam: V3) -> TissueSample {
        // The structures in the order they win where they overlap: bowel, the aorta (or the
        // iliacs below the bifurcation), its branches and the LRV, the IVC, mesenteric fat,
        // the spine, the abdominal wall, the liver, crura, psoas, then the cavity.
        let depth = -q[2];
        if depth < 0.0 {
            return TissueSample::default();
        }
        if let Some(b) = self.bowel_at(pw, beam) {
            return b;
        }
        // The pressurised vessels do not deform: they move as bodies with the tissue around.
        let slice = self.slice(q[1]);
        let (radial, dist) = slice.radial(pw);
        let (vessel, beyond_vessel_mm) = if q[1] >= self.bifurcation_y {
            (self.aorta_at(&slice, pw, radial, dist, beam), dist - slice.radius)
        } else {
            self.iliac_at(&slice, pw, beam)
        };
        if let Some(v) = vessel {
            return v;
        }
        let found = self
            .branch_at(pw, beam)
            .or_else(|| self.sma_at(&slice, pw, beam))
            .or_else(|| self.ivc_at(slice.center, pw, beam))
            .or_else(|| spine_at(slice.spine_top, pw, beam))
            .or_else(|| self.wall_at(depth, q, beam))
            .or_else(|| self.liver_at(&slice, depth, q, beam))
            .or_else(|| self.crus_at(&slice, radial, dist, q))
            .or_else(|| self.psoas_at(&slice, pw, q));
        found.unwrap_or_else(|| self.cavity_at(q, beyond_vessel_mm))
    }
}

impl Scene<'_> {
    /// A bowel loop at `pw`, if one contains it: a layered wall (echogenic mucosa, hypoechoic
    /// muscularis), then gas (a bright interface with ring-down, nothing passes beyond: the
    /// dirty shadow) or fluid (anechoic, barely attenuating: enhancement behind it).
    fn bowel_at(&self, pw: V3, beam: V3) -> Option<TissueSample> {
        for g in &self.bowel {
            if pw[0] < g.lo[0]
                || pw[0] > g.hi[0]
                || pw[1] < g.lo[1]
                || pw[1] > g.hi[1]
                || pw[2] < g.lo[2]
                || pw[2] > g.hi[2]
            {
                continue;
            }
            let (r, n) =
                Tube { a: g.a, axis: g.axis, length: g.length, radius: g.radius, label: Label::BowelWall }.distance(pw);
            if r >= g.radius {
                continue;
            }
            let inner = g.radius - g.wall;
            if r >= inner {
                let mucosa = r - inner < 0.5 * g.wall;
                return Some(TissueSample {
                    diffuse: if mucosa { 0.6 } else { 0.2 },
                    specular: specular(1.5, n, beam),
                    attenuation: self.soft_attenuation * 1.5,
                    label: Label::BowelWall,
                    ..TissueSample::default()
                });
            }
            if !g.gas {
                return Some(TissueSample {
                    diffuse: 0.012,
                    attenuation: 0.1,
                    label: Label::BowelContent,
                    ..TissueSample::default()
                });
            }
            let shell = r > inner - 1.5;
            return Some(TissueSample {
                diffuse: if shell { 2.5 } else { 0.05 },
                specular: if shell { specular(12.0, n, beam) + 3.0 } else { 0.0 },
                attenuation: if shell { 12.0 } else { 80.0 },
                reverb: if shell { 0.5 } else { 0.0 },
                label: Label::Gas,
            });
        }
        None
    }

    /// A vessel wall sample of echogenicity `gain` (1: v1's aortic wall).
    fn vessel_wall(&self, gain: f64, n: V3, beam: V3, label: Label) -> TissueSample {
        TissueSample {
            diffuse: (0.35 * gain) as f32,
            specular: specular(3.5 * gain, n, beam),
            attenuation: self.soft_attenuation * 1.5,
            label,
            ..TissueSample::default()
        }
    }

    /// Blood: anechoic, barely attenuating.
    fn blood(label: Label) -> TissueSample {
        TissueSample { diffuse: 0.003, attenuation: 0.18, label, ..TissueSample::default() }
    }

    /// The aorta at `pw` (wall, plaque, lumen or thrombus), if `pw` is inside its outer
    /// radius; `radial` and `dist` are from [`AortaSlice::radial`].
    fn aorta_at(&self, slice: &AortaSlice, pw: V3, radial: V3, dist: f64, beam: V3) -> Option<TissueSample> {
        let r_out = slice.radius;
        if dist >= r_out {
            return None;
        }
        let r_in = r_out - self.patient.aorta.wall_mm;
        if dist >= r_out - self.plaque_max_mm && self.in_plaque(pw[1], radial, r_out - dist) {
            let n = [radial[0] / dist, radial[1] / dist, radial[2] / dist];
            // Calcium: strongly reflecting and absorbing (as cortical bone): the shadow.
            return Some(TissueSample {
                diffuse: 1.6,
                specular: specular(6.0, n, beam) + 1.0,
                attenuation: 40.0,
                label: Label::Plaque,
                ..TissueSample::default()
            });
        }
        if dist < r_in {
            return Some(self.lumen_at(slice, pw, dist, r_in));
        }
        let n = [radial[0] / dist, radial[1] / dist, radial[2] / dist];
        Some(self.vessel_wall(self.wall_gain, n, beam, Label::AortaWall))
    }

    /// Whether a plaque covers height `y` at the angle of `radial` within `from_outer_mm` of
    /// the outer wall.
    fn in_plaque(&self, y: f64, radial: V3, from_outer_mm: f64) -> bool {
        self.plaques.iter().any(|p| {
            if y < p.y0 || y > p.y1 || from_outer_mm > p.thickness {
                return false;
            }
            let angle = radial[0].atan2(radial[2]);
            let d = (angle - p.angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            d.abs() <= p.half_arc
        })
    }

    /// Inside the aortic wall (`dist` from the axis, inner radius `r_in`): blood, or in an
    /// aneurysm the mural thrombus around the residual channel (the patient's thrombus rule).
    fn lumen_at(&self, slice: &AortaSlice, pw: V3, dist: f64, r_in: f64) -> TissueSample {
        let (c, t) = (slice.center, slice.tangent);
        // Aneurysms carry eccentric mural thrombus: a residual channel of blood hugs the
        // posterior wall; the rest of the sac is layered, hypoechoic thrombus.
        let rule = self.patient.aorta.thrombus;
        let thrombus = (r_in - rule.onset_lumen_radius_mm).max(0.0) * rule.growth;
        if thrombus > 0.5 {
            let r_lumen = r_in - thrombus;
            let shift = r_in - r_lumen - 0.5;
            let lc = [c[0] - 0.3 * shift, c[1], c[2] - 0.95 * shift];
            let lr = sub(pw, lc);
            let lr_along = dot(lr, t);
            let lr_perp = [lr[0] - lr_along * t[0], lr[1] - lr_along * t[1], lr[2] - lr_along * t[2]];
            if norm(lr_perp) > r_lumen {
                let layers = 0.7 + 0.3 * (std::f64::consts::TAU * dist / 2.5).cos();
                return TissueSample {
                    diffuse: (0.09 * layers) as f32,
                    attenuation: self.soft_attenuation,
                    label: Label::Thrombus,
                    ..TissueSample::default()
                };
            }
        }
        Self::blood(Label::AortaLumen)
    }

    /// The common iliac arteries below the bifurcation: two tubes diverging from the
    /// centreline; their sections in a transverse plane are ellipses widened by 1/cos of the
    /// divergence. Returns the sample, if any, and the distance beyond the nearer wall.
    fn iliac_at(&self, slice: &AortaSlice, pw: V3, beam: V3) -> (Option<TissueSample>, f64) {
        let (r, c) = (self.iliac_radius, self.iliac_cos);
        let mut beyond = f64::INFINITY;
        for side in [1.0, -1.0] {
            let dx = (pw[0] - (slice.center[0] + side * slice.iliac_dx)) * c;
            let dz = pw[2] - slice.center[2];
            let d = (dx * dx + dz * dz).sqrt();
            if d < r {
                let n = [dx / d.max(1e-9), 0.0, dz / d.max(1e-9)];
                let s = if d > r * (1.0 - ILIAC_WALL_FRACTION * 2.0) {
                    self.vessel_wall(self.wall_gain, n, beam, Label::Iliac)
                } else {
                    Self::blood(Label::Iliac)
                };
                return (Some(s), 0.0);
            }
            beyond = beyond.min(d - r);
        }
        (None, beyond)
    }

    /// A tube-shaped vessel sample: wall (outer 20 % of the radius) or blood.
    fn tube_sample(&self, d: f64, radius: f64, n: V3, beam: V3, label: Label) -> TissueSample {
        if d > 0.75 * radius { self.vessel_wall(0.8, n, beam, label) } else { Self::blood(label) }
    }

    /// Renal arteries, left renal vein, coeliac trunk.
    fn branch_at(&self, pw: V3, beam: V3) -> Option<TissueSample> {
        if pw[1] < self.branch_y[0] || pw[1] > self.branch_y[1] {
            return None;
        }
        self.branches.iter().find_map(|t| {
            let (d, n) = t.distance(pw);
            (d < t.radius).then(|| self.tube_sample(d, t.radius, n, beam, t.label))
        })
    }

    /// The SMA and the hyperechoic mesenteric fat sheathing it.
    fn sma_at(&self, slice: &AortaSlice, pw: V3, beam: V3) -> Option<TissueSample> {
        let [sx, sz] = slice.sma;
        if sx.is_nan() || sz.is_nan() {
            return None;
        }
        let (dx, dz) = (pw[0] - sx, pw[2] - sz);
        let d = (dx * dx + dz * dz).sqrt();
        let r = self.sma_radius;
        if d < r {
            let n = [dx / d.max(1e-9), 0.0, dz / d.max(1e-9)];
            return Some(self.tube_sample(d, r, n, beam, Label::Sma));
        }
        if d < r + self.fat_sheath {
            let texture = 0.75 + 0.5 * value_noise(self.seed ^ 0xFA7, pw, 2.0);
            return Some(TissueSample {
                diffuse: (0.6 * texture) as f32,
                attenuation: self.soft_attenuation * 1.2,
                label: Label::MesentericFat,
                ..TissueSample::default()
            });
        }
        None
    }

    /// The liver's left lobe under the abdominal wall (rest position `q`, `depth` under the
    /// skin), above the vessels; fine, homogeneous parenchyma with a bright capsule.
    fn liver_at(&self, slice: &AortaSlice, depth: f64, q: V3, beam: V3) -> Option<TissueSample> {
        if slice.liver <= 0.0 {
            return None;
        }
        let lateral = (q[0] - 10.0) / 75.0;
        let below_wall = depth - self.wall_bottom;
        let floor = -(slice.center[2] + slice.radius + 8.0) - self.wall_bottom;
        let thickness = (slice.liver * (1.0 - lateral * lateral)).min(floor);
        if below_wall < 0.0 || below_wall >= thickness {
            return None;
        }
        let capsule = thickness - below_wall < 0.8;
        let texture = 0.85 + 0.3 * value_noise(self.seed ^ 0x11FE, q, 4.0);
        Some(TissueSample {
            diffuse: (0.3 * texture) as f32,
            specular: if capsule { specular(2.0, [0.0, 0.0, 1.0], beam) } else { 0.0 },
            attenuation: self.soft_attenuation * 1.1,
            label: Label::Liver,
            ..TissueSample::default()
        })
    }

    /// The crura: hypoechoic muscular bands around the aorta's sides and front, cranially.
    fn crus_at(&self, slice: &AortaSlice, radial: V3, dist: f64, q: V3) -> Option<TissueSample> {
        if slice.crus <= 0.5 {
            return None;
        }
        let from_wall = dist - slice.radius - 0.5;
        if from_wall < 0.0 || from_wall > slice.crus || radial[2] < -0.5 * dist {
            return None;
        }
        let striation = 0.8 + 0.2 * (std::f64::consts::TAU * q[1] / 2.0).cos();
        Some(TissueSample {
            diffuse: (0.16 * striation) as f32,
            attenuation: self.soft_attenuation * 2.0,
            label: Label::Crus,
            ..TissueSample::default()
        })
    }

    /// The psoas muscles beside the vertebral body, growing caudally: hypoechoic, striated.
    fn psoas_at(&self, slice: &AortaSlice, pw: V3, q: V3) -> Option<TissueSample> {
        if slice.psoas <= 0.0 {
            return None;
        }
        let half = 0.5 * self.patient.organs.psoas.width_mm * slice.psoas;
        let cz = slice.spine_top - 12.0;
        let (ex, ez) = ((pw[0].abs() - (22.0 + half)) / half, (pw[2] - cz) / (0.8 * half + 4.0));
        if ex * ex + ez * ez >= 1.0 {
            return None;
        }
        let striation = 0.8 + 0.2 * (std::f64::consts::TAU * q[2] / 1.8 + 0.3 * q[0].sin()).cos();
        Some(TissueSample {
            diffuse: (0.17 * striation) as f32,
            attenuation: self.soft_attenuation * 2.0,
            label: Label::Psoas,
            ..TissueSample::default()
        })
    }

    /// The IVC at `pw`: an elliptic tube beside the aorta (centre `c`), flattened by probe force.
    fn ivc_at(&self, c: V3, pw: V3, beam: V3) -> Option<TissueSample> {
        let ivc = &self.patient.ivc;
        let (cx, cz) = (c[0] + ivc.offset_mm[0], c[2] + ivc.offset_mm[1]);
        let a = 0.5 * ivc.width_mm * self.ivc_width_factor;
        let b = 0.5 * ivc.height_mm * self.ivc_height_factor;
        let (ex, ez) = ((pw[0] - cx) / a, (pw[2] - cz) / b);
        let e = ex * ex + ez * ez;
        if e >= 1.0 {
            return None;
        }
        let wall = e > 0.85;
        let n = {
            let (nx, nz) = (ex / a, ez / b);
            let l = (nx * nx + nz * nz).sqrt().max(1e-9);
            [nx / l, 0.0, nz / l]
        };
        Some(TissueSample {
            diffuse: if wall { 0.35 } else { 0.008 },
            specular: if wall { specular(1.5, n, beam) } else { 0.0 },
            attenuation: 0.2,
            label: Label::Ivc,
            ..TissueSample::default()
        })
    }

    /// The abdominal wall at `depth` under the skin (rest position `q`): skin, subcutaneous fat
    /// or muscle; `None` below it.
    fn wall_at(&self, depth: f64, q: V3, beam: V3) -> Option<TissueSample> {
        let soft = self.soft_attenuation;
        if depth < self.skin {
            return Some(TissueSample {
                diffuse: 1.0,
                attenuation: soft * 1.6,
                label: Label::Skin,
                ..TissueSample::default()
            });
        }
        if depth < self.fat_bottom {
            return Some(self.fat_at(depth, q, beam));
        }
        if depth < self.wall_bottom {
            let striation = 0.75 + 0.25 * (std::f64::consts::TAU * depth / 1.6 + 0.2 * q[0].sin()).cos();
            let near_peritoneum = self.wall_bottom - depth < 0.8;
            return Some(TissueSample {
                diffuse: (0.33 * striation) as f32,
                specular: if near_peritoneum { specular(2.5, [0.0, 0.0, 1.0], beam) } else { 0.0 },
                attenuation: soft * 2.0,
                label: Label::Muscle,
                ..TissueSample::default()
            });
        }
        None
    }

    /// Hypoechoic fat crossed by thin, slightly wavy echogenic septa.
    fn fat_at(&self, depth: f64, q: V3, beam: V3) -> TissueSample {
        let seed = self.seed;
        let wave = 2.5 * (q[0] / 13.0 + q[1] / 29.0).sin() + 4.0 * (value_noise(seed ^ 0x5E98, q, 18.0) - 0.5);
        let cell = floor((depth + wave) / 4.0) as i32;
        let h = hash3(seed ^ 0x5E97, cell, floor(q[0] / 25.0) as i32, floor(q[1] / 25.0) as i32);
        let phase = (h >> 40) as f64 / (1u64 << 24) as f64;
        let within = (depth + wave) / 4.0 - f64::from(cell);
        let septum = (within - phase).abs() < 0.05 && h & 3 != 0;
        let near_fascia = self.fat_bottom - depth < 0.7;
        TissueSample {
            diffuse: if septum { 0.42 } else { 0.15 },
            specular: if near_fascia { specular(2.0, [0.0, 0.0, 1.0], beam) } else { 0.0 },
            attenuation: self.soft_attenuation * 1.2,
            label: Label::Fat,
            ..TissueSample::default()
        }
    }

    /// Bowel and mesentery: heterogeneous; bright retroperitoneal fat hugs the great vessels
    /// (`beyond_vessel_mm` outside the aortic or iliac wall).
    fn cavity_at(&self, q: V3, beyond_vessel_mm: f64) -> TissueSample {
        let diffuse =
            if beyond_vessel_mm < 3.0 { 0.45 } else { 0.32 * (0.3 + 0.7 * value_noise(self.seed ^ 0xB0E1, q, 6.0)) };
        TissueSample {
            diffuse: diffuse as f32,
            attenuation: self.soft_attenuation,
            label: Label::Cavity,
            ..TissueSample::default()
        }
    }
}

/// The vertebral body behind the aorta (its top at `spine_top`): bright cortex, then an
/// acoustic shadow.
fn spine_at(spine_top: f64, pw: V3, beam: V3) -> Option<TissueSample> {
    let (sx, sz) = (pw[0] / 24.0, (pw[2] - (spine_top - 16.0)) / 16.0);
    let s = sx * sx + sz * sz;
    if s >= 1.0 {
        return None;
    }
    let cortex = pw[2] > spine_top - 2.0;
    let n = {
        let (nx, nz) = (sx / 24.0, sz / 16.0);
        let l = (nx * nx + nz * nz).sqrt().max(1e-9);
        [nx / l, 0.0, nz / l]
    };
    Some(TissueSample {
        diffuse: if cortex { 1.2 } else { 0.3 },
        specular: if cortex { specular(8.0, n, beam) + 0.5 } else { 0.0 },
        attenuation: 30.0,
        label: Label::Spine,
        ..TissueSample::default()
    })
}

/// A homogeneous medium: uniform diffuse scattering and attenuation, for calibration tests.
#[derive(Clone, Copy, Debug)]
pub struct Phantom {
    /// Scatterer seed.
    pub seed: u64,
    /// Diffuse amplitude.
    pub diffuse: f32,
    /// Attenuation, dB/cm/MHz.
    pub attenuation_db_cm_mhz: f32,
}

impl Medium for Phantom {
    fn seed(&self) -> u64 {
        self.seed
    }

    fn coupling(&self) -> f32 {
        1.0
    }

    fn rest(&self, p: V3) -> V3 {
        p
    }

    fn eval(&self, _p: V3, _q: V3, _beam: V3) -> TissueSample {
        TissueSample {
            diffuse: self.diffuse,
            attenuation: self.attenuation_db_cm_mhz,
            label: Label::Phantom,
            ..TissueSample::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indentation_and_force_are_inverse_and_monotone() {
        for f in [0.0, 1.0, 5.0, 15.0, 40.0] {
            let d = indentation_mm(0.45, f);
            assert!((contact_force_n(0.45, d) - f).abs() < 1e-6, "{f} → {d}");
        }
        assert!(indentation_mm(0.45, 15.0) > indentation_mm(0.45, 5.0));
        assert!(indentation_mm(0.9, 15.0) < indentation_mm(0.45, 15.0), "stiffer wall, less indentation");
        assert!(indentation_mm(0.45, 1e6) <= MAX_INDENTATION_MM);
    }
}
