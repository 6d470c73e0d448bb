//! The tissue model: what the ultrasound beam meets at each point.
//!
//! A [`Scene`] is one instant of one patient under one probe: the probe's indentation of the
//! abdominal wall (from force and stiffness), breathing lift, aortic pulsation, IVC compression
//! and bowel gas pushed aside are all resolved when the scene is built, so evaluating a point is
//! cheap. [`Phantom`] is a homogeneous medium for calibrating the image formation.
//!
//! Echogenicities are linear amplitudes relative to skin (0 dB); specular terms are coherent
//! reflections scaled by the angle between the beam and the interface normal.

use crate::patient::Patient;
use crate::probe::{ProbePose, ScannerSettings, V3};
use crate::rng::hash3;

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
    /// Aortic lumen (blood).
    AortaLumen = 6,
    /// Inferior vena cava (lumen and wall).
    Ivc = 7,
    /// Vertebral body.
    Spine = 8,
    /// Bowel gas.
    Gas = 9,
    /// Homogeneous phantom material.
    Phantom = 10,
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
    let (ix, iy, iz) = (x.floor(), y.floor(), z.floor());
    let (fx, fy, fz) = (x - ix, y - iy, z - iz);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(fx), s(fy), s(fz));
    let h = |dx: i32, dy: i32, dz: i32| {
        (hash3(seed, ix as i32 + dx, iy as i32 + dy, iz as i32 + dz) >> 40) as f64 / (1u64 << 24) as f64
    };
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

#[derive(Clone, Copy)]
struct GasPocket {
    center: V3,
    radius: f64,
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
    gas: Vec<GasPocket>,
    soft_attenuation: f32,
    /// Aorta sampled every [`TABLE_STEP_MM`] in y from `table_y0`: centre now (displaced with
    /// the tissue, as a body), outer radius now, tangent, top of the vertebral body.
    table: Vec<AortaSlice>,
    table_y0: f64,
}

/// Resolution of the per-scene aorta table along y, mm.
const TABLE_STEP_MM: f64 = 0.5;

#[derive(Clone, Copy)]
struct AortaSlice {
    center: V3,
    radius: f64,
    tangent: V3,
    spine_top: f64,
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

impl<'p> Scene<'p> {
    /// The scene under `pose` pressed with `force_n` at time `t_s`. The pose is the probe face
    /// where it meets the resting skin; the face then moves with the breathing wall and sinks
    /// by the indentation along its beam.
    pub fn new(patient: &'p Patient, pose: &ProbePose, force_n: f64, t_s: f64, settings: &ScannerSettings) -> Self {
        let layers = patient.layers();
        let indentation = indentation_mm(patient.stiffness_n_per_mm, force_n);
        let lift = patient.breathing.amplitude_mm * patient.breathing_phase(t_s);
        let squeeze = (1.0 - force_n.max(0.0) / IVC_COLLAPSE_FORCE_N).max(IVC_MIN_HEIGHT);
        let beam_axis = pose.axis(2);
        // Gas is pushed sideways out of the probe's path and squeezed as the wall is indented.
        let gas = patient
            .gas
            .iter()
            .map(|g| {
                let rel = sub(g.center_mm, pose.position_mm);
                let lateral = [rel[0], rel[1], 0.0];
                let rho = norm(lateral).max(1e-6);
                let push = 0.8 * indentation * (-(rho * rho) / (2.0 * 30.0 * 30.0)).exp();
                let dir = if rho > 1e-3 { [lateral[0] / rho, lateral[1] / rho, 0.0] } else { [1.0, 0.0, 0.0] };
                GasPocket {
                    center: [g.center_mm[0] + push * dir[0], g.center_mm[1] + push * dir[1], g.center_mm[2]],
                    radius: g.radius_mm * (1.0 - 0.4 * indentation / MAX_INDENTATION_MM),
                }
            })
            .collect();
        let height_above_skin = pose.position_mm[2];
        let coupling = if height_above_skin > 1.0 { 0.0 } else { ((force_n - 0.2) / 1.0).clamp(0.0, 1.0) as f32 };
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
            gas,
            soft_attenuation: settings.attenuation_db_cm_mhz as f32,
            table: Vec::new(),
            table_y0: 0.0,
        };
        let cl = &patient.aorta.centerline_mm;
        let (y0, y1) = (cl[0][1], cl[cl.len() - 1][1]);
        let n = ((y1 - y0) / TABLE_STEP_MM).ceil() as usize + 1;
        scene.table_y0 = y0;
        scene.table = (0..n)
            .map(|k| {
                let y = (y0 + k as f64 * TABLE_STEP_MM).min(y1);
                let c = patient.aorta_center(y);
                let u = scene.displacement(c);
                let rest_d = patient.aorta_diameter(y);
                AortaSlice {
                    center: [c[0] + u[0], c[1] + u[1], c[2] + u[2]],
                    radius: 0.5 * rest_d * scene.pulse,
                    tangent: patient.aorta_tangent(y),
                    spine_top: c[2] + u[2] - 0.5 * rest_d - patient.spine_offset_mm,
                }
            })
            .collect();
        // Gas pockets ride on the tissue displacement as well.
        for i in 0..scene.gas.len() {
            let u = scene.displacement(scene.gas[i].center);
            let c = &mut scene.gas[i].center;
            *c = [c[0] + u[0], c[1] + u[1], c[2] + u[2]];
        }
        scene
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

    /// The aorta table entry for height `y` (linear interpolation of centre and radius).
    fn slice(&self, y: f64) -> AortaSlice {
        let f = ((y - self.table_y0) / TABLE_STEP_MM).clamp(0.0, (self.table.len() - 1) as f64);
        let k = (f.floor() as usize).min(self.table.len().saturating_sub(2));
        let t = f - k as f64;
        let (a, b) = (self.table[k], self.table[(k + 1).min(self.table.len() - 1)]);
        let lerp = |x: f64, y: f64| x + (y - x) * t;
        AortaSlice {
            center: [lerp(a.center[0], b.center[0]), lerp(a.center[1], b.center[1]), lerp(a.center[2], b.center[2])],
            radius: lerp(a.radius, b.radius),
            tangent: if t < 0.5 { a.tangent } else { b.tangent },
            spine_top: lerp(a.spine_top, b.spine_top),
        }
    }

    /// Displacement of the tissue that rests at `q` (indentation along the beam, breathing lift).
    pub fn displacement(&self, q: V3) -> V3 {
        let depth = (-q[2]).max(0.0);
        let rel = sub(q, self.face);
        let rho2 = rel[0] * rel[0] + rel[1] * rel[1];
        let w_indent =
            (-depth / INDENT_DECAY_MM).exp() * (-rho2 / (2.0 * INDENT_FOOTPRINT_MM * INDENT_FOOTPRINT_MM)).exp();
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
        // The structures in the order they win where they overlap: gas, the aorta, the IVC, the
        // spine, then the layers of the abdominal wall and the cavity below them.
        let depth = -q[2];
        if depth < 0.0 {
            return TissueSample::default();
        }
        if let Some(gas) = self.gas_at(pw, beam) {
            return gas;
        }
        // The pressurised aorta does not deform: it moves as a body with the tissue around it.
        let slice = self.slice(q[1]);
        let (radial, dist) = slice.radial(pw);
        let found = self
            .aorta_at(&slice, pw, radial, dist, beam)
            .or_else(|| self.ivc_at(slice.center, pw, beam))
            .or_else(|| spine_at(slice.spine_top, pw, beam))
            .or_else(|| self.wall_at(depth, q, beam));
        found.unwrap_or_else(|| self.cavity_at(pw, q, dist - slice.radius, slice.spine_top))
    }
}

impl Scene<'_> {
    /// Bowel gas at `pw`, if a pocket contains it.
    fn gas_at(&self, pw: V3, beam: V3) -> Option<TissueSample> {
        for g in &self.gas {
            let rel = sub(pw, g.center);
            let r = norm(rel);
            if r < g.radius {
                let n = [rel[0] / r.max(1e-9), rel[1] / r.max(1e-9), rel[2] / r.max(1e-9)];
                // The gas–tissue interface reflects almost everything (a thick bright arc with
                // ring-down); the gas behind it passes nothing (the shadow).
                let shell = r > g.radius - 1.5;
                return Some(TissueSample {
                    diffuse: if shell { 2.5 } else { 0.05 },
                    specular: if shell { specular(12.0, n, beam) + 3.0 } else { 0.0 },
                    attenuation: if shell { 12.0 } else { 80.0 },
                    reverb: if shell { 0.5 } else { 0.0 },
                    label: Label::Gas,
                });
            }
        }
        None
    }

    /// The aorta at `pw` (wall, lumen or thrombus), if `pw` is inside its outer radius; `radial`
    /// and `dist` are from [`AortaSlice::radial`].
    fn aorta_at(&self, slice: &AortaSlice, pw: V3, radial: V3, dist: f64, beam: V3) -> Option<TissueSample> {
        let r_out = slice.radius;
        let r_in = r_out - self.patient.aorta.wall_mm;
        if dist < r_in {
            return Some(self.lumen_at(slice, pw, dist, r_in));
        }
        if dist < r_out {
            let n = [radial[0] / dist, radial[1] / dist, radial[2] / dist];
            return Some(TissueSample {
                diffuse: 0.35,
                specular: specular(3.5, n, beam),
                attenuation: self.soft_attenuation * 1.5,
                reverb: 0.0,
                label: Label::AortaWall,
            });
        }
        None
    }

    /// Inside the aortic wall (`dist` from the axis, inner radius `r_in`): blood, or in an
    /// aneurysm the thrombus around the residual channel.
    fn lumen_at(&self, slice: &AortaSlice, pw: V3, dist: f64, r_in: f64) -> TissueSample {
        let (c, t) = (slice.center, slice.tangent);
        // Aneurysms carry eccentric mural thrombus: a residual channel of blood hugs the
        // posterior wall; the rest of the sac is layered, hypoechoic thrombus.
        let thrombus = (r_in - 11.0).max(0.0) * 0.55;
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
                    specular: 0.0,
                    attenuation: self.soft_attenuation,
                    reverb: 0.0,
                    label: Label::AortaLumen,
                };
            }
        }
        TissueSample { diffuse: 0.003, specular: 0.0, attenuation: 0.18, reverb: 0.0, label: Label::AortaLumen }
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
            reverb: 0.0,
            label: Label::Ivc,
        })
    }

    /// The abdominal wall at `depth` under the skin (rest position `q`): skin, subcutaneous fat
    /// or muscle; `None` below it.
    fn wall_at(&self, depth: f64, q: V3, beam: V3) -> Option<TissueSample> {
        let soft = self.soft_attenuation;
        if depth < self.skin {
            return Some(TissueSample {
                diffuse: 1.0,
                specular: 0.0,
                attenuation: soft * 1.6,
                reverb: 0.0,
                label: Label::Skin,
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
                reverb: 0.0,
                label: Label::Muscle,
            });
        }
        None
    }

    /// Hypoechoic fat crossed by thin, slightly wavy echogenic septa.
    fn fat_at(&self, depth: f64, q: V3, beam: V3) -> TissueSample {
        let seed = self.seed;
        let wave = 2.5 * (q[0] / 13.0 + q[1] / 29.0).sin() + 4.0 * (value_noise(seed ^ 0x5E98, q, 18.0) - 0.5);
        let cell = ((depth + wave) / 4.0).floor() as i32;
        let h = hash3(seed ^ 0x5E97, cell, (q[0] / 25.0).floor() as i32, (q[1] / 25.0).floor() as i32);
        let phase = (h >> 40) as f64 / (1u64 << 24) as f64;
        let within = (depth + wave) / 4.0 - f64::from(cell);
        let septum = (within - phase).abs() < 0.05 && h & 3 != 0;
        let near_fascia = self.fat_bottom - depth < 0.7;
        TissueSample {
            diffuse: if septum { 0.42 } else { 0.15 },
            specular: if near_fascia { specular(2.0, [0.0, 0.0, 1.0], beam) } else { 0.0 },
            attenuation: self.soft_attenuation * 1.2,
            reverb: 0.0,
            label: Label::Fat,
        }
    }

    /// Bowel and mesentery: heterogeneous; bright retroperitoneal fat hugs the great vessels
    /// (`beyond_aorta_mm` outside the aortic wall) and the psoas lies beside the spine.
    fn cavity_at(&self, pw: V3, q: V3, beyond_aorta_mm: f64, spine_top: f64) -> TissueSample {
        let texture = 0.3 + 0.7 * value_noise(self.seed ^ 0xB0E1, q, 6.0);
        let periaortic = beyond_aorta_mm < 3.0;
        let psoas = (pw[0].abs() - 40.0).abs() < 14.0 && (pw[2] - spine_top).abs() < 18.0;
        let diffuse = if periaortic {
            0.45
        } else if psoas {
            0.18
        } else {
            0.32 * texture
        };
        TissueSample {
            diffuse: diffuse as f32,
            specular: 0.0,
            attenuation: self.soft_attenuation,
            reverb: 0.0,
            label: Label::Cavity,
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
        reverb: 0.0,
        label: Label::Spine,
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
            specular: 0.0,
            attenuation: self.attenuation_db_cm_mhz,
            reverb: 0.0,
            label: Label::Phantom,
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
