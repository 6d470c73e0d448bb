//! PNG figures of `aorta mpc experiment` (like the thesis' Figs 30–35), drawn on the
//! perception crate's canvas and bitmap font.

use std::path::Path;

use aorta_mpc::experiment::TraceRow;
use aorta_perception::overlay::{Rgb, RgbCanvas};

const BACKGROUND: Rgb = [20, 22, 28];
const AXIS: Rgb = [150, 150, 150];
const TEXT: Rgb = [255, 255, 255];
const ROBOT: Rgb = [40, 200, 240];
const DESIRED: Rgb = [60, 220, 90];
const OBSTACLE: Rgb = [240, 70, 60];
const LIMIT: Rgb = [250, 210, 40];

/// One curve: points and colour.
type Curve<'a> = (&'a [(f64, f64)], Rgb);

/// A panel with axes, a title, range labels, curves and horizontal reference lines.
struct Panel<'a> {
    title: &'a str,
    x_label: &'a str,
    curves: Vec<Curve<'a>>,
    /// The first `fit` curves set the axes; the others are clipped to them.
    fit: usize,
    levels: Vec<(f64, Rgb)>,
    /// Drawn as crosses, not joined (scatter plots).
    markers: bool,
}

fn range(panel: &Panel<'_>) -> ((f64, f64), (f64, f64)) {
    let pts = panel.curves.iter().take(panel.fit).flat_map(|c| c.0.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    for &(l, _) in &panel.levels {
        y0 = y0.min(l);
        y1 = y1.max(l);
    }
    // Empty or flat data (or NaN): a unit range.
    if x1.partial_cmp(&x0) != Some(std::cmp::Ordering::Greater) {
        x1 = x0 + 1.0;
    }
    if y1.partial_cmp(&y0) != Some(std::cmp::Ordering::Greater) {
        y1 = y0 + 1.0;
    }
    let (px, py) = (0.05 * (x1 - x0), 0.05 * (y1 - y0));
    ((x0 - px, x1 + px), (y0 - py, y1 + py))
}

fn draw(c: &mut RgbCanvas, at: (f64, f64), size: (f64, f64), panel: &Panel<'_>) {
    let ((x0, x1), (y0, y1)) = range(panel);
    let (left, top) = at;
    let (w, h) = size;
    let px = |x: f64| left + w * (x - x0) / (x1 - x0);
    let py = |y: f64| top + h * (1.0 - (y - y0) / (y1 - y0));
    c.text(left as i64, (top - 24.0) as i64, 2, TEXT, panel.title);
    c.line((left, top), (left, top + h), 1, AXIS);
    c.line((left, top + h), (left + w, top + h), 1, AXIS);
    c.text((left - 4.0) as i64, (top + h + 6.0) as i64, 1, AXIS, &format!("{x0:.2}"));
    c.text((left + w - 40.0) as i64, (top + h + 6.0) as i64, 1, AXIS, &format!("{x1:.2} {}", panel.x_label));
    c.text((left + 4.0) as i64, (top + 2.0) as i64, 1, AXIS, &format!("{y1:.3}"));
    c.text((left + 4.0) as i64, (top + h - 12.0) as i64, 1, AXIS, &format!("{y0:.3}"));
    for &(level, colour) in &panel.levels {
        let y = py(level);
        let mut x = left;
        while x < left + w {
            c.line((x, y), ((x + 6.0).min(left + w), y), 1, colour);
            x += 12.0;
        }
    }
    let inside = |p: &(f64, f64)| (x0..=x1).contains(&p.0) && (y0..=y1).contains(&p.1);
    if panel.markers {
        for (points, colour) in &panel.curves {
            for p in points.iter().filter(|p| inside(p)) {
                c.cross(px(p.0), py(p.1), 4.0, 1, *colour);
            }
        }
        return;
    }
    for (points, colour) in panel.curves.iter().rev() {
        for p in points.windows(2) {
            if inside(&p[0]) && inside(&p[1]) {
                c.line((px(p[0].0), py(p[0].1)), (px(p[1].0), py(p[1].1)), 2, *colour);
            }
        }
    }
}

/// Writes distance.png, speed.png, trajectory.png and position_error.png for one trial.
pub fn experiment_figures(dir: &Path, trace: &[TraceRow], v_max: f64, title: &str) -> Result<(), String> {
    let (w, h) = (900usize, 380usize);
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let series = |f: &dyn Fn(&TraceRow) -> f64| -> Vec<(f64, f64)> { trace.iter().map(|r| (r.t_s, f(r))).collect() };
    let distance = series(&|r| r.distance_m);
    let speed = series(&|r| norm(r.v));
    let error = series(&|r| norm([0, 1, 2].map(|k| r.p[k] - r.p_desired[k])));
    let legend = |c: &mut RgbCanvas, items: &[(&str, Rgb)]| {
        let mut x = 60;
        for (label, colour) in items {
            c.text(x, h as i64 - 22, 2, *colour, label);
            x += 18 * label.len() as i64 + 30;
        }
    };
    let single = |name: &str, panel: Panel<'_>, items: &[(&str, Rgb)]| -> Result<(), String> {
        let mut c = RgbCanvas::new(w, h, BACKGROUND);
        c.text(60, 8, 2, AXIS, title);
        draw(&mut c, (60.0, 70.0), (800.0, 250.0), &panel);
        legend(&mut c, items);
        c.save_png(&dir.join(name))
    };
    single(
        "distance.png",
        Panel {
            title: "MINIMUM HUMAN-ROBOT DISTANCE (M)",
            x_label: "S",
            curves: vec![(&distance, ROBOT)],
            fit: 1,
            markers: false,
            levels: vec![(0.0, OBSTACLE)],
        },
        &[("DISTANCE", ROBOT), ("CONTACT", OBSTACLE)],
    )?;
    single(
        "speed.png",
        Panel {
            title: "EE SPEED (M/S)",
            x_label: "S",
            curves: vec![(&speed, ROBOT)],
            fit: 1,
            markers: false,
            levels: vec![(v_max, LIMIT)],
        },
        &[("SPEED", ROBOT), ("V MAX", LIMIT)],
    )?;
    single(
        "position_error.png",
        Panel {
            title: "POSITION ERROR |P - P_D| (M)",
            x_label: "S",
            curves: vec![(&error, ROBOT)],
            fit: 1,
            markers: false,
            levels: vec![],
        },
        &[("ERROR", ROBOT)],
    )?;
    // 3-D trajectory as two projections: x-y (top view) and x-z (side view).
    let proj = |f: &dyn Fn(&TraceRow) -> [f64; 3], a: usize, b: usize| -> Vec<(f64, f64)> {
        trace.iter().map(|r| (f(r)[a], f(r)[b])).collect()
    };
    let (robot_xy, desired_xy, obstacle_xy) =
        (proj(&|r| r.p, 0, 1), proj(&|r| r.p_desired, 0, 1), proj(&|r| r.p_obstacle, 0, 1));
    let (robot_xz, desired_xz, obstacle_xz) =
        (proj(&|r| r.p, 0, 2), proj(&|r| r.p_desired, 0, 2), proj(&|r| r.p_obstacle, 0, 2));
    let mut c = RgbCanvas::new(w, h, BACKGROUND);
    c.text(60, 8, 2, AXIS, title);
    let top = Panel {
        title: "TRAJECTORY, TOP VIEW (X-Y, M)",
        x_label: "X",
        curves: vec![(&robot_xy, ROBOT), (&desired_xy, DESIRED), (&obstacle_xy, OBSTACLE)],
        fit: 2,
        markers: false,
        levels: vec![],
    };
    let side = Panel {
        title: "SIDE VIEW (X-Z, M)",
        x_label: "X",
        curves: vec![(&robot_xz, ROBOT), (&desired_xz, DESIRED), (&obstacle_xz, OBSTACLE)],
        fit: 2,
        markers: false,
        levels: vec![],
    };
    draw(&mut c, (60.0, 70.0), (370.0, 250.0), &top);
    draw(&mut c, (490.0, 70.0), (370.0, 250.0), &side);
    legend(&mut c, &[("EE", ROBOT), ("DESIRED", DESIRED), ("SPHERE", OBSTACLE)]);
    c.save_png(&dir.join("trajectory.png"))
}

/// Colours for several series (one per patient).
const SERIES: [Rgb; 6] = [ROBOT, DESIRED, OBSTACLE, LIMIT, [200, 120, 240], [240, 150, 60]];

/// The cost per level-2 iteration of each exam (thesis Fig. 26), one line per exam, with the
/// exams' names as a legend.
pub fn cost_figure(path: &Path, series: &[(String, Vec<f64>)]) -> Result<(), String> {
    let points: Vec<Vec<(f64, f64)>> =
        series.iter().map(|(_, c)| c.iter().enumerate().map(|(i, v)| (i as f64, *v)).collect()).collect();
    let curves: Vec<Curve<'_>> =
        points.iter().enumerate().map(|(i, p)| (p.as_slice(), SERIES[i % SERIES.len()])).collect();
    let mut c = RgbCanvas::new(900, 520, BACKGROUND);
    let fit = curves.len();
    let panel = Panel {
        title: "cost c per level-2 iteration (mm)",
        x_label: "iteration",
        curves,
        fit,
        levels: vec![],
        markers: false,
    };
    draw(&mut c, (70.0, 60.0), (780.0, 400.0), &panel);
    for (i, (name, _)) in series.iter().enumerate() {
        c.text(720, 70 + 16 * i as i64, 1, SERIES[i % SERIES.len()], name);
    }
    c.save_png(path)
}

/// Bland–Altman plot: (mean of measured and true, measured − true) with the bias and the 95 %
/// limits of agreement.
pub fn bland_altman(
    path: &Path,
    points: &[(f64, f64)],
    bias: f64,
    limits: [f64; 2],
    title: &str,
) -> Result<(), String> {
    let mut c = RgbCanvas::new(900, 520, BACKGROUND);
    let panel = Panel {
        title,
        x_label: "mm (mean)",
        curves: vec![(points, ROBOT)],
        fit: 1,
        levels: vec![(bias, DESIRED), (limits[0], LIMIT), (limits[1], LIMIT), (0.0, AXIS)],
        markers: true,
    };
    draw(&mut c, (70.0, 60.0), (780.0, 400.0), &panel);
    c.text(
        70,
        490,
        1,
        TEXT,
        &format!("measured - true (mm): bias {bias:+.2}, limits of agreement {:+.2} / {:+.2}", limits[0], limits[1]),
    );
    c.save_png(path)
}
