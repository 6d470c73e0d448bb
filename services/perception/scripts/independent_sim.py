#!/usr/bin/env python3
"""Transverse abdominal phantoms rendered by an independent physics simulator (PyMUST).

The project's perception is trained and tested on frames of its own simulator
(`services/sim`). This script renders a second, independent evaluation set with PyMUST
(Garcia, "SIMUS: an open-source simulator for medical ultrasound imaging", Comput. Methods
Programs Biomed. 2022; the Python port of the MUST toolbox):

1. a seeded phantom per frame: skin, subcutaneous fat, rectus muscle, peritoneum, bowel and
   mesenteric fat, the aorta (echogenic wall, anechoic lumen, mural thrombus in some), the IVC
   to the patient's right, the SMA anterior with its fat collar, the left renal vein in some,
   the vertebral body behind (bright surface, acoustic shadow), the psoas muscles and, in some,
   a bowel-gas reflector with its shadow and reverberation;
2. point scatterers at random positions (uniform density) with Gaussian reflection
   coefficients scaled per region (speckle);
3. `pymust.simus` (2-D, frequency-domain point-scatterer model) for the RF signals of the
   128 elements of the C5-2v convex array after one diverging-wave transmit (all elements at
   zero delay: the array's curvature makes the wave diverge), with 0.5 dB/cm/MHz attenuation;
4. `pymust.rf2iq` (I/Q demodulation), `pymust.dasmtx` (delay-and-sum on a polar grid),
   envelope, time-gain compensation, log compression and scan conversion to the same square
   sector-image layout as the project's frames (apex at the top centre, 60° sector).

Output: the project's dataset format (`services/perception/src/dataset.rs`), split `test`,
every row marked `purpose = evaluation-only` so `aorta perception train` refuses the set.
The aorta mask is wall + lumen (the outer ellipse), as the project's masks; extra truth per
frame: SMA and IVC masks (`sma_mask`, `ivc_mask`) and centres, so the evaluation can count
frames where a look-alike vessel was measured as the aorta. `phantoms.json` holds every
phantom's parameters.

Coordinates: x lateral (mm, image right = the patient's left, the radiological convention of
transverse views), d depth below the centre of the probe face (mm). PyMUST's frame has z = 0
at the chord of the array; the centre of curvature lies at z = -h (h, the apothem).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pymust
from PIL import Image
from scipy import ndimage

#: Bumped whenever the rendering changes, so cached envelopes are not reused.
RENDER_VERSION = 3
#: Output frame side, px (the shipped model's input).
SIZE_PX = 256
#: Displayed sector, degrees (the project's frames use 60°; the C5-2v spans ≈ 75°).
SECTOR_DEG = 60.0
#: Speed of sound, m/s.
SOUND_SPEED = 1540.0


@dataclass
class Phantom:
    """One transverse section; lengths in mm, angles in degrees."""

    index: int
    fat_mm: float
    muscle_mm: float
    aorta_x_mm: float
    aorta_d_mm: float
    aorta_minor_mm: float
    aorta_major_mm: float
    aorta_angle_deg: float
    wall_mm: float
    thrombus_mm: float
    thrombus_angle_deg: float
    ivc_x_mm: float
    ivc_d_mm: float
    ivc_width_mm: float
    ivc_height_mm: float
    sma_x_mm: float
    sma_d_mm: float
    sma_diameter_mm: float
    renal_vein: bool
    vertebra_x_mm: float
    vertebra_d_mm: float
    vertebra_radius_mm: float
    gas: bool
    gas_x_mm: float
    gas_d_mm: float
    gas_width_mm: float
    depth_mm: float
    gain_db: float
    dynamic_range_db: float
    noise_db: float
    tgc_fraction: float
    bmi: float
    seed: int = 0
    density_per_mm2: float = 0.55


def draw_phantom(seed: int, index: int, n: int, order: np.ndarray, density: float) -> Phantom:
    """Draws phantom `index` of `n`; the outer diameters are stratified over 14–60 mm."""
    rng = np.random.default_rng([seed, index])
    outer = 14.0 + 46.0 * (order[index] + rng.uniform()) / n
    fat = rng.uniform(8.0, 40.0)
    muscle = rng.uniform(6.0, 14.0)
    ratio = rng.uniform(1.0, 1.12)
    minor, major = outer, outer * ratio
    wall = rng.uniform(1.5, 2.5) if outer < 30 else rng.uniform(2.0, 3.0)
    thrombus = rng.uniform(0.2, 0.4) * (outer / 2 - wall) if outer >= 30 and rng.uniform() < 0.6 else 0.0
    top = fat + muscle + 14.0 + major / 2
    centre_d = rng.uniform(max(50.0, top), max(top, 120.0))
    # Imaging depth as a sonographer sets it: the vertebra's surface in view, 10 mm steps.
    depth = float(np.clip(10.0 * math.ceil((centre_d + major / 2 + 25.0) / 10.0), 90.0, 150.0))
    # Keep the whole aorta inside the sector (its rim 6° inside the edge).
    r_c = centre_d + 50.0
    max_x = r_c * math.tan(math.radians(SECTOR_DEG / 2 - 6.0)) - major / 2
    aorta_x = rng.uniform(-1.0, 1.0) * min(25.0, max(0.0, max_x))
    ivc_w, ivc_h = rng.uniform(18.0, 28.0), rng.uniform(8.0, 16.0)
    ivc_x = aorta_x - (outer / 2 + rng.uniform(5.0, 15.0) + ivc_w / 2)
    ivc_d = centre_d + rng.uniform(-8.0, 4.0)
    sma = rng.uniform(6.0, 8.0)
    sma_d = max(centre_d - minor / 2 - rng.uniform(5.0, 14.0) - sma / 2, fat + muscle + 8.0)
    sma_x = aorta_x + rng.uniform(-5.0, 5.0)
    vr = rng.uniform(18.0, 24.0)
    vertebra_x = aorta_x - rng.uniform(5.0, 18.0)
    vertebra_d = centre_d + minor / 2 + rng.uniform(3.0, 10.0) + vr
    gas = bool(rng.uniform() < 0.35)
    gas_w = rng.uniform(10.0, 25.0)
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    gas_x = aorta_x + side * (major / 2 + gas_w / 2 + rng.uniform(8.0, 20.0))
    gas_d = fat + muscle + rng.uniform(6.0, 20.0)
    return Phantom(
        index=index,
        fat_mm=fat,
        muscle_mm=muscle,
        aorta_x_mm=aorta_x,
        aorta_d_mm=centre_d,
        aorta_minor_mm=minor,
        aorta_major_mm=major,
        aorta_angle_deg=rng.uniform(-30.0, 30.0),
        wall_mm=wall,
        thrombus_mm=thrombus,
        thrombus_angle_deg=rng.uniform(0.0, 360.0),
        ivc_x_mm=ivc_x,
        ivc_d_mm=ivc_d,
        ivc_width_mm=ivc_w,
        ivc_height_mm=ivc_h,
        sma_x_mm=sma_x,
        sma_d_mm=sma_d,
        sma_diameter_mm=sma,
        renal_vein=bool(rng.uniform() < 0.3),
        vertebra_x_mm=vertebra_x,
        vertebra_d_mm=vertebra_d,
        vertebra_radius_mm=vr,
        gas=gas,
        gas_x_mm=gas_x,
        gas_d_mm=gas_d,
        gas_width_mm=gas_w,
        depth_mm=depth,
        gain_db=rng.uniform(-4.0, 4.0),
        dynamic_range_db=rng.uniform(42.0, 55.0),
        noise_db=rng.uniform(-68.0, -56.0),
        tgc_fraction=rng.uniform(0.8, 1.0),
        # Subcutaneous fat thickness as a BMI proxy (≈ 20 at 8 mm, ≈ 38 at 40 mm).
        bmi=20.0 + (fat - 8.0) * 0.56,
        seed=seed,
        density_per_mm2=density,
    )


def ellipse_inside(x, d, cx, cd, a, b, angle_deg):
    """Points inside the ellipse of semi-axes a (along angle) and b."""
    t = math.radians(angle_deg)
    u = (x - cx) * math.cos(t) + (d - cd) * math.sin(t)
    v = -(x - cx) * math.sin(t) + (d - cd) * math.cos(t)
    return (u / a) ** 2 + (v / b) ** 2 <= 1.0


def smooth_field(rng, x, d, scale_mm: float, strength: float):
    """A smooth random multiplicative texture, 1 ± strength, correlation length scale_mm."""
    grid = rng.standard_normal((64, 64))
    grid = ndimage.gaussian_filter(grid, 1.5)
    grid /= grid.std() + 1e-12
    gx = (x / scale_mm) % 64
    gd = (d / scale_mm) % 64
    return np.exp(strength * ndimage.map_coordinates(grid, [gd, gx], order=1, mode="wrap"))


def amplitudes(p: Phantom, x, d, theta, r, radius_mm, rng):
    """Reflection-coefficient scale of each scatterer (region by region)."""
    amp = np.full(x.shape, 0.9)  # bowel and mesentery: the default intraperitoneal texture
    layer_curve = 0.0006 * x**2  # the layers bow slightly under the pressed probe
    dl = d - layer_curve
    amp[dl < p.fat_mm + p.muscle_mm + 2.0] = 1.4  # peritoneal line / preperitoneal fat
    amp[dl < p.fat_mm + p.muscle_mm] = 0.55  # rectus muscle
    amp[(dl >= p.fat_mm - 1.0) & (dl < p.fat_mm)] = 1.6  # fascia
    amp[dl < p.fat_mm - 1.0] = 0.35  # subcutaneous fat (hypoechoic)
    amp[dl < 2.0] = 1.5  # skin
    amp *= smooth_field(rng, x, d, 6.0, 0.35)
    # Retroperitoneal fat around the great vessels (brighter).
    retro = d > p.aorta_d_mm - p.aorta_minor_mm / 2 - 6.0
    amp[retro] *= 1.15
    # Psoas muscles beside the vertebra (hypoechoic).
    for side in (-1.0, 1.0):
        inside = ellipse_inside(
            x, d, p.vertebra_x_mm + side * (p.vertebra_radius_mm + 12.0), p.vertebra_d_mm - 2.0, 12.0, 16.0, 0.0
        )
        amp[inside] = 0.45
    # Left renal vein between the SMA and the aorta (thin, anechoic).
    if p.renal_vein:
        lrv_d = (p.sma_d_mm + p.sma_diameter_mm / 2 + p.aorta_d_mm - p.aorta_minor_mm / 2) / 2
        amp[ellipse_inside(x, d, p.aorta_x_mm + 8.0, lrv_d, 14.0, 2.0, -8.0)] = 0.03
    # SMA: fat collar, wall, lumen.
    rs = p.sma_diameter_mm / 2
    dist = np.hypot(x - p.sma_x_mm, d - p.sma_d_mm)
    amp[dist < rs + 3.0] = 1.7
    amp[dist < rs] = 2.0
    amp[dist < rs - 1.0] = 0.02
    # IVC: thin wall, anechoic oval.
    a, b = p.ivc_width_mm / 2, p.ivc_height_mm / 2
    amp[ellipse_inside(x, d, p.ivc_x_mm, p.ivc_d_mm, a + 1.0, b + 1.0, 0.0)] = 1.5
    amp[ellipse_inside(x, d, p.ivc_x_mm, p.ivc_d_mm, a, b, 0.0)] = 0.03
    # Aorta: echogenic wall, thrombus crescent, anechoic lumen.
    am, bm = p.aorta_major_mm / 2, p.aorta_minor_mm / 2
    ang = p.aorta_angle_deg
    amp[ellipse_inside(x, d, p.aorta_x_mm, p.aorta_d_mm, am, bm, ang)] = 2.6
    inner = ellipse_inside(x, d, p.aorta_x_mm, p.aorta_d_mm, am - p.wall_mm, bm - p.wall_mm, ang)
    amp[inner] = 0.45 if p.thrombus_mm > 0 else 0.02
    if p.thrombus_mm > 0:
        # The lumen is a smaller ellipse shifted away from the thrombus.
        t = math.radians(p.thrombus_angle_deg)
        shift = p.thrombus_mm / 2
        lumen = ellipse_inside(
            x,
            d,
            p.aorta_x_mm - shift * math.cos(t),
            p.aorta_d_mm - shift * math.sin(t),
            am - p.wall_mm - p.thrombus_mm / 2,
            bm - p.wall_mm - p.thrombus_mm / 2,
            ang,
        )
        amp[lumen] = 0.02
    # Vertebral body: bright anterior cortex, shadow behind (along the beam from the apex).
    rv = p.vertebra_radius_mm
    apex_d = -radius_mm
    bone_theta = math.atan2(p.vertebra_x_mm, p.vertebra_d_mm - apex_d)
    bone_r = math.hypot(p.vertebra_x_mm, p.vertebra_d_mm - apex_d)

    def entry(theta_arr, cr, ct, rad):
        # Distance from the apex to the first crossing of the circle (centre at polar cr, ct).
        s = cr * np.sin(theta_arr - ct)
        hit = np.abs(s) < rad
        out = np.full(theta_arr.shape, np.inf)
        out[hit] = cr * np.cos(theta_arr[hit] - ct) - np.sqrt(rad**2 - s[hit] ** 2)
        return out

    r_abs = r + radius_mm
    r_entry = entry(theta, bone_r, bone_theta, rv)
    cortex = (r_abs >= r_entry) & (r_abs < r_entry + 2.0)
    behind = r_abs >= r_entry + 2.0
    amp[behind] *= 0.06
    amp[cortex] = 14.0
    # Bowel gas: a bright curved interface, reverberation lines beneath, dirty shadow.
    if p.gas:
        gr = p.gas_width_mm / 2
        g_theta = math.atan2(p.gas_x_mm, p.gas_d_mm + gr - apex_d)
        g_r = math.hypot(p.gas_x_mm, p.gas_d_mm + gr - apex_d)
        g_entry = entry(theta, g_r, g_theta, gr)
        hit = np.isfinite(g_entry)
        surface = hit & (r_abs >= g_entry) & (r_abs < g_entry + 1.2)
        below = hit & (r_abs >= g_entry + 1.2)
        amp[below] *= 0.1
        # Reverberation: echoes at multiples of the probe-to-gas distance, fading.
        gap = g_entry - radius_mm
        for k in (2, 3):
            band = hit & (np.abs(r_abs - (radius_mm + k * gap)) < 0.8)
            amp[band] = 4.0 / k
        amp[surface] = 20.0
    return amp


def masks(p: Phantom, x, d, in_fan):
    """Aorta (wall + lumen), SMA and IVC masks on the output grid."""
    aorta = ellipse_inside(
        x, d, p.aorta_x_mm, p.aorta_d_mm, p.aorta_major_mm / 2, p.aorta_minor_mm / 2, p.aorta_angle_deg
    )
    sma = np.hypot(x - p.sma_x_mm, d - p.sma_d_mm) <= p.sma_diameter_mm / 2
    ivc = ellipse_inside(x, d, p.ivc_x_mm, p.ivc_d_mm, p.ivc_width_mm / 2 + 1.0, p.ivc_height_mm / 2 + 1.0, 0.0)
    return aorta & in_fan, sma & in_fan, ivc & in_fan


def output_geometry(depth_mm: float, radius_mm: float):
    """The project's frame layout (`services/sim/src/render.rs`, `Geometry::new`)."""
    half = math.radians(SECTOR_DEG / 2)
    width_mm = 2.0 * (radius_mm + depth_mm) * math.sin(half)
    z_top = radius_mm * math.cos(half) - radius_mm
    height_mm = depth_mm - z_top
    mm_per_px = max(width_mm / SIZE_PX, height_mm / SIZE_PX)
    origin = ((SIZE_PX - 1) / 2, -z_top / mm_per_px)
    j, i = np.meshgrid(np.arange(SIZE_PX), np.arange(SIZE_PX))
    x = (j - origin[0]) * mm_per_px
    d = (i - origin[1]) * mm_per_px
    theta = np.arctan2(x, d + radius_mm)
    r = np.hypot(x, d + radius_mm) - radius_mm
    in_fan = (np.abs(theta) <= half) & (r >= 0) & (r <= depth_mm)
    return mm_per_px, x, d, theta, r, in_fan


def cache_path(p: Phantom, cache: Path) -> Path:
    """The cached envelope of phantom `p` (keyed by its parameters and the render version)."""
    key = hashlib.sha256(json.dumps([RENDER_VERSION, asdict(p)], sort_keys=True).encode()).hexdigest()[:16]
    return cache / f"env_{p.index:03d}_{key}.npz"


def envelope(p: Phantom, cache: Path):
    """The beamformed envelope on the polar grid (cached by phantom and render version)."""
    path = cache_path(p, cache)
    if path.exists():
        z = np.load(path)
        return z["env"], z["theta"], z["r"], float(z["seconds"])
    start = time.time()
    param = pymust.getparam("C5-2v")
    param.attenuation = 0.5
    param.fs = 4 * param.fc
    radius_mm = param.radius * 1e3
    _, _, _, h = param.getElementPositions()
    h_mm = float(np.ravel(h)[0]) * 1e3
    rng = np.random.default_rng([p.seed, p.index, 7])
    half = math.radians(SECTOR_DEG / 2 + 1.0)
    r_max = p.depth_mm + 2.0
    area = half * ((radius_mm + r_max) ** 2 - radius_mm**2)
    n = int(p.density_per_mm2 * area)
    theta = rng.uniform(-half, half, n)
    r_abs = np.sqrt(rng.uniform(radius_mm**2, (radius_mm + r_max) ** 2, n))
    x = r_abs * np.sin(theta)
    d = r_abs * np.cos(theta) - radius_mm
    amp = amplitudes(p, x, d, theta, r_abs - radius_mm, radius_mm, rng)
    # Thin the weak scatterers (lumens, shadows) to a quarter at twice the amplitude: the mean
    # backscattered intensity (density × amplitude²) is unchanged and simus' cost, linear in
    # the scatterer count, falls.
    keep = (amp >= 0.1) | (rng.uniform(size=n) < 0.25)
    amp = np.where(amp >= 0.1, amp, 2.0 * amp)[keep]
    x, d, theta, r_abs = x[keep], d[keep], theta[keep], r_abs[keep]
    rc = rng.standard_normal(x.size) * amp
    # PyMUST frame: z from the chord; the probe face's centre lies at z = R - h.
    xm = x * 1e-3
    zm = (d + radius_mm - h_mm) * 1e-3
    delays = np.zeros((1, param.Nelements))
    opt = pymust.utils.Options()
    opt.WaitBar = False
    opt.ParPool = False
    opt.dBThresh = -20.0
    opt.ElementSplitting = 1
    # simus keeps half of the period 1/df; with FrequencyStep 2 that period is exactly the
    # deepest round trip, so the full inverse FFT below (not simus' truncated RF) holds every
    # echo without wrap-around, at half the frequency samples.
    opt.FrequencyStep = 2.0
    import logging

    logging.disable(logging.WARNING)
    _, spectrum = pymust.simus(xm, zm, rc, delays, param, opt)
    logging.disable(logging.NOTSET)
    nf_full = spectrum.shape[0]
    nt = int(math.ceil(param.fs / 2 / param.fc * (nf_full - 1)))
    rf = np.fft.irfft(np.conj(spectrum), nt, axis=0)
    t_needed = 2 * (r_max + radius_mm) * 1e-3 / SOUND_SPEED + 10e-6
    rf = rf[: min(rf.shape[0], int(t_needed * param.fs))]
    # Electronic noise, relative to the RF's RMS.
    rms = float(np.sqrt(np.mean(rf**2)))
    rf = rf + rng.standard_normal(rf.shape) * rms * 10 ** (p.noise_db / 20)
    iq = pymust.rf2iq(rf, param.fs, param.fc)
    n_lines, n_samples = 192, int(p.depth_mm / 0.3)
    th = np.linspace(-math.radians(SECTOR_DEG / 2), math.radians(SECTOR_DEG / 2), n_lines)
    rr = np.linspace(0.5, p.depth_mm, n_samples)
    TH, RR = np.meshgrid(th, rr)
    gx = (RR + radius_mm) * np.sin(TH) * 1e-3
    gz = ((RR + radius_mm) * np.cos(TH) - h_mm) * 1e-3
    param.fnumber = 1.5
    bf = np.zeros(gx.size, dtype=np.complex64)
    flat_x, flat_z = gx.ravel(order="F"), gz.ravel(order="F")
    iq_flat = iq.flatten(order="F")
    chunk = 12000
    for s in range(0, flat_x.size, chunk):
        m = pymust.dasmtx(1j * np.array(iq.shape), flat_x[s : s + chunk], flat_z[s : s + chunk], delays, param)
        bf[s : s + chunk] = m @ iq_flat
    env = np.abs(bf).reshape(gx.shape, order="F")
    seconds = time.time() - start
    np.savez_compressed(path, env=env, theta=th, r=rr, seconds=seconds)
    return env, th, rr, seconds


def render(p: Phantom, out: Path, cache: Path):
    """Renders one frame, its masks and its manifest row."""
    env, th, rr, seconds = envelope(p, cache)
    radius_mm = pymust.getparam("C5-2v").radius * 1e3
    # TGC: compensate (a fraction of) the nominal round-trip attenuation, 0.5 dB/cm/MHz.
    atten_db = 2 * 0.5 * 3.57 * rr / 10.0 * p.tgc_fraction
    env = env * 10 ** (atten_db[:, None] / 20)
    # Diverging-wave spreading: the 2-D field falls as 1/sqrt(r) each way.
    env = env * np.sqrt((rr[:, None] + radius_mm) / radius_mm)
    mm_per_px, x, d, theta, r, in_fan = output_geometry(p.depth_mm, radius_mm)
    ti = (theta - th[0]) / (th[1] - th[0])
    ri = (r - rr[0]) / (rr[1] - rr[0])
    sc = ndimage.map_coordinates(env, [ri, ti], order=1, mode="nearest")
    ref = np.percentile(sc[in_fan], 99.5)
    db = 20 * np.log10(np.maximum(sc, 1e-12) / ref) + p.gain_db
    img = np.clip((db + p.dynamic_range_db) / (p.dynamic_range_db + 6.0) * 255.0, 0, 255)
    img[~in_fan] = 0
    aorta, sma, ivc = masks(p, x, d, in_fan)
    name = f"PM{p.index:03d}_0000"
    test = out / "test"
    test.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img.astype(np.uint8)).save(test / f"{name}.png")
    for suffix, m in (("mask", aorta), ("sma", sma), ("ivc", ivc)):
        Image.fromarray((m * 255).astype(np.uint8)).save(test / f"{name}.{suffix}.png")

    def centre(m):
        ys, xs = np.nonzero(m)
        return (float(xs.mean()), float(ys.mean())) if xs.size else (float("nan"), float("nan"))

    (acx, acy), (scx, scy), (icx, icy) = centre(aorta), centre(sma), centre(ivc)
    return {
        "split": "test",
        "patient": f"PM{p.index:03d}",
        "file": f"test/{name}.png",
        "mask": f"test/{name}.mask.png",
        "view": "on",
        "aorta_visible": int(aorta.any()),
        "diameter_mm": round(p.aorta_minor_mm, 3),
        "ellipse_major_mm": round(p.aorta_major_mm, 3),
        "bmi": round(p.bmi, 1),
        "gas": int(p.gas),
        "force_n": 0.0,
        "frequency_mhz": 3.57,
        "depth_mm": p.depth_mm,
        "gain_db": round(p.gain_db, 2),
        "dynamic_range_db": round(p.dynamic_range_db, 1),
        "t_s": 0.0,
        "mm_per_px": round(mm_per_px, 6),
        "purpose": "evaluation-only",
        "sma_mask": f"test/{name}.sma.png" if sma.any() else "",
        "ivc_mask": f"test/{name}.ivc.png" if ivc.any() else "",
        "aorta_cx_px": round(acx, 2),
        "aorta_cy_px": round(acy, 2),
        "sma_cx_px": round(scx, 2),
        "sma_cy_px": round(scy, 2),
        "ivc_cx_px": round(icx, 2),
        "ivc_cy_px": round(icy, 2),
        "thrombus": int(p.thrombus_mm > 0),
        "render_s": round(seconds, 1),
    }


def _work(job):
    p, out, cache = job
    row = render(p, Path(out), Path(cache))
    print(f"frame {p.index}: outer {p.aorta_minor_mm:.1f} mm at {p.aorta_d_mm:.0f} mm, {row['render_s']} s", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="dataset directory to write")
    ap.add_argument("--n", type=int, default=40, help="phantoms (≥ 1)")
    ap.add_argument("--seed", type=int, default=20, help="seed of the phantoms and scatterers")
    ap.add_argument("--jobs", type=int, default=1, help="frames rendered in parallel")
    ap.add_argument("--density", type=float, default=0.55, help="scatterers per mm² of the image plane")
    ap.add_argument("--only", type=int, default=None, help="render only this phantom (a preview)")
    ap.add_argument("--cache", type=Path, default=None, help="envelope cache (default OUT/.cache)")
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="write only the frames whose envelopes are cached (a look at a render under way); simulate nothing",
    )
    args = ap.parse_args(argv)
    if args.n < 1:
        print("--n must be at least 1", file=sys.stderr)
        return 2
    cache = args.cache or args.out / ".cache"
    cache.mkdir(parents=True, exist_ok=True)
    order = np.random.default_rng([args.seed, 999]).permutation(args.n)
    phantoms = [draw_phantom(args.seed, k, args.n, order, args.density) for k in range(args.n)]
    if args.only is not None:
        phantoms = [phantoms[args.only]]
    if args.cached_only:
        phantoms = [p for p in phantoms if cache_path(p, cache).exists()]
        if not phantoms:
            print(f"--cached-only: no cached envelopes in {cache}", file=sys.stderr)
            return 2
    jobs = [(p, str(args.out), str(cache)) for p in phantoms]
    start = time.time()
    rows = []

    def write_manifest():
        # Rewritten after every frame, in phantom order, so an interrupted render leaves a
        # readable set of the frames done (and a rerun resumes from the cache).
        done = sorted(rows, key=lambda r: r["patient"])
        cols = list(done[0].keys())
        with open(args.out / "manifest.csv", "w") as f:
            f.write(",".join(cols) + "\n")
            for row in done:
                f.write(",".join(str(row[c]) for c in cols) + "\n")

    if args.jobs > 1:
        import multiprocessing

        with multiprocessing.Pool(args.jobs) as pool:
            for row in pool.imap_unordered(_work, jobs, chunksize=1):
                rows.append(row)
                write_manifest()
    else:
        for job in jobs:
            rows.append(_work(job))
            write_manifest()
    with open(args.out / "phantoms.json", "w") as f:
        meta = {
            "purpose": "evaluation-only",
            "simulator": f"PyMUST {pymust.__version__ if hasattr(pymust, '__version__') else '0.1.9'} simus, C5-2v",
            "render_version": RENDER_VERSION,
            "seed": args.seed,
            "phantoms": [asdict(p) for p in phantoms],
        }
        json.dump(meta, f, indent=1)
    total = sum(r["render_s"] for r in rows)
    print(
        json.dumps(
            {"out": str(args.out), "frames": len(rows), "render_cpu_s": round(total, 1), "wall_s": round(time.time() - start, 1)}
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
