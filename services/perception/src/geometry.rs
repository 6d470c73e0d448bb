//! Geometry of a segmented aorta (thesis §4.1): threshold, largest connected component, the
//! exact minimum enclosing circle (Welzl) and a least-squares ellipse of its boundary.
//!
//! Image coordinates in pixels, as the simulator's ground truth: x to the right (column), y down
//! (row), the centre of pixel `(c, r)` at `(c, r)` (so a 512-wide image's centre is x = 255.5).
//! The boundary is taken on the pixel edges between the component and the outside ("crack"
//! points: the midpoint of each such edge), so a rasterised disc of radius R gives a circle of
//! radius ≈ R, not R − ½.

use nalgebra::{Matrix3, Vector3};

/// A 2-D point, px.
pub type Point = [f64; 2];

/// A circle, px.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    /// Centre x (right), px.
    pub cx: f64,
    /// Centre y (down), px.
    pub cy: f64,
    /// Radius, px.
    pub r: f64,
}

impl Circle {
    /// Whether `p` lies inside or on the circle (with a relative tolerance for rounding).
    pub fn contains(&self, p: &Point) -> bool {
        let d = ((p[0] - self.cx).powi(2) + (p[1] - self.cy).powi(2)).sqrt();
        d <= self.r * (1.0 + 1e-9) + 1e-9
    }

    fn from_two(a: &Point, b: &Point) -> Circle {
        let (cx, cy) = ((a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0);
        Circle { cx, cy, r: ((a[0] - cx).powi(2) + (a[1] - cy).powi(2)).sqrt() }
    }

    /// The circumcircle of three points; `None` when they are (nearly) collinear.
    fn from_three(a: &Point, b: &Point, c: &Point) -> Option<Circle> {
        let (bx, by) = (b[0] - a[0], b[1] - a[1]);
        let (cx, cy) = (c[0] - a[0], c[1] - a[1]);
        let d = 2.0 * (bx * cy - by * cx);
        if d.abs() < 1e-12 {
            return None;
        }
        let (b2, c2) = (bx * bx + by * by, cx * cx + cy * cy);
        let ux = (cy * b2 - by * c2) / d;
        let uy = (bx * c2 - cx * b2) / d;
        Some(Circle { cx: ux + a[0], cy: uy + a[1], r: (ux * ux + uy * uy).sqrt() })
    }
}

/// An ellipse, px.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipse {
    /// Centre x, px.
    pub cx: f64,
    /// Centre y, px.
    pub cy: f64,
    /// Full major axis (diameter), px.
    pub major: f64,
    /// Full minor axis (diameter), px — the obliquity-corrected aorta diameter.
    pub minor: f64,
    /// Angle of the major axis from the +x axis towards +y (down), degrees in (−90, 90].
    pub angle_deg: f64,
}

/// Errors of the geometry.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// The mask's size does not match width × height.
    #[error("mask has {len} pixels, expected {width}×{height}")]
    Size {
        /// Pixels given.
        len: usize,
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// Too few boundary points or a degenerate (e.g. one-pixel-wide) region for an ellipse.
    #[error("no ellipse fits {0} boundary points")]
    Degenerate(usize),
}

/// The largest 8-connected component of the pixels `>= threshold`, as row-major indices.
pub fn largest_component(mask: &[u8], width: usize, height: usize, threshold: u8) -> Result<Vec<usize>, GeometryError> {
    if mask.len() != width * height {
        return Err(GeometryError::Size { len: mask.len(), width, height });
    }
    let mut label = vec![0u32; mask.len()];
    let mut best: Vec<usize> = Vec::new();
    let mut stack = Vec::new();
    let mut next = 0u32;
    for start in 0..mask.len() {
        if mask[start] < threshold || label[start] != 0 {
            continue;
        }
        next += 1;
        let mut comp = Vec::new();
        label[start] = next;
        stack.push(start);
        while let Some(i) = stack.pop() {
            comp.push(i);
            let (x, y) = ((i % width) as isize, (i / width) as isize);
            for dy in -1..=1isize {
                for dx in -1..=1isize {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= width as isize || ny >= height as isize {
                        continue;
                    }
                    let j = ny as usize * width + nx as usize;
                    if mask[j] >= threshold && label[j] == 0 {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
        if comp.len() > best.len() {
            best = comp;
        }
    }
    best.sort_unstable();
    Ok(best)
}

/// Crack points of a region: the midpoint of every pixel edge between the region and the
/// outside (image borders count as outside).
pub fn boundary_points(region: &[usize], width: usize, height: usize) -> Vec<Point> {
    let mut inside = vec![false; width * height];
    for &i in region {
        inside[i] = true;
    }
    let mut out = Vec::new();
    for &i in region {
        let (x, y) = (i % width, i / width);
        let (fx, fy) = (x as f64, y as f64);
        if x == 0 || !inside[i - 1] {
            out.push([fx - 0.5, fy]);
        }
        if x + 1 == width || !inside[i + 1] {
            out.push([fx + 0.5, fy]);
        }
        if y == 0 || !inside[i - width] {
            out.push([fx, fy - 0.5]);
        }
        if y + 1 == height || !inside[i + width] {
            out.push([fx, fy + 0.5]);
        }
    }
    out
}

/// Centres of the region's pixels that touch the outside (4-neighbourhood; image borders count
/// as outside). They include every vertex of the region's convex hull, so their minimum
/// enclosing circle is that of all the region's pixel centres (DESIGN §6).
pub fn edge_pixel_centres(region: &[usize], width: usize, height: usize) -> Vec<Point> {
    let mut inside = vec![false; width * height];
    for &i in region {
        inside[i] = true;
    }
    region
        .iter()
        .filter(|&&i| {
            let (x, y) = (i % width, i / width);
            x == 0
                || y == 0
                || x + 1 == width
                || y + 1 == height
                || !inside[i - 1]
                || !inside[i + 1]
                || !inside[i - width]
                || !inside[i + width]
        })
        .map(|&i| [(i % width) as f64, (i / width) as f64])
        .collect()
}

/// A deterministic permutation (Welzl's expected-linear time needs a random order; a fixed seed
/// keeps results reproducible).
fn shuffled(points: &[Point]) -> Vec<Point> {
    let mut v = points.to_vec();
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    for i in (1..v.len()).rev() {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        v.swap(i, (s % (i as u64 + 1)) as usize);
    }
    v
}

/// The exact minimum enclosing circle of `points` (Welzl 1991, iterative move-to-front form,
/// expected O(n)); `None` for no points.
pub fn min_enclosing_circle(points: &[Point]) -> Option<Circle> {
    let p = shuffled(points);
    let mut c = Circle { cx: p.first()?[0], cy: p.first()?[1], r: 0.0 };
    for i in 1..p.len() {
        if c.contains(&p[i]) {
            continue;
        }
        c = Circle { cx: p[i][0], cy: p[i][1], r: 0.0 };
        for j in 0..i {
            if c.contains(&p[j]) {
                continue;
            }
            c = Circle::from_two(&p[i], &p[j]);
            for k in 0..j {
                if c.contains(&p[k]) {
                    continue;
                }
                // p[i], p[j] on the boundary and p[k] outside: the circle through all three.
                c = Circle::from_three(&p[i], &p[j], &p[k]).unwrap_or_else(|| {
                    // Collinear: the two farthest apart span it.
                    let pairs = [(&p[i], &p[j]), (&p[i], &p[k]), (&p[j], &p[k])];
                    pairs
                        .iter()
                        .map(|(a, b)| Circle::from_two(a, b))
                        .fold(Circle { cx: 0.0, cy: 0.0, r: -1.0 }, |m, c| if c.r > m.r { c } else { m })
                });
            }
        }
    }
    Some(c)
}

/// Direct least-squares ellipse fit (Fitzgibbon, Pilu & Fisher 1999, in the numerically stable
/// form of Halíř & Flusser 1998): minimises the algebraic distance Σ(a x² + b xy + c y² + d x +
/// e y + f)² subject to 4ac − b² = 1, which always yields an ellipse.
pub fn fit_ellipse(points: &[Point]) -> Result<Ellipse, GeometryError> {
    let n = points.len();
    if n < 6 {
        return Err(GeometryError::Degenerate(n));
    }
    // Centre and scale the data for conditioning.
    let (mx, my) = points.iter().fold((0.0, 0.0), |(sx, sy), p| (sx + p[0], sy + p[1]));
    let (mx, my) = (mx / n as f64, my / n as f64);
    let s = (points.iter().map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2)).sum::<f64>() / n as f64).sqrt();
    if s <= 0.0 {
        return Err(GeometryError::Degenerate(n));
    }
    let mut s1 = Matrix3::zeros();
    let mut s2 = Matrix3::zeros();
    let mut s3 = Matrix3::zeros();
    for p in points {
        let (x, y) = ((p[0] - mx) / s, (p[1] - my) / s);
        let d1 = Vector3::new(x * x, x * y, y * y);
        let d2 = Vector3::new(x, y, 1.0);
        s1 += d1 * d1.transpose();
        s2 += d1 * d2.transpose();
        s3 += d2 * d2.transpose();
    }
    let s3_inv = s3.try_inverse().ok_or(GeometryError::Degenerate(n))?;
    let t = -s3_inv * s2.transpose();
    let m = s1 + s2 * t;
    // Premultiply by C1⁻¹ with C1 = [[0,0,2],[0,−1,0],[2,0,0]].
    let m = Matrix3::new(
        m[(2, 0)] / 2.0,
        m[(2, 1)] / 2.0,
        m[(2, 2)] / 2.0,
        -m[(1, 0)],
        -m[(1, 1)],
        -m[(1, 2)],
        m[(0, 0)] / 2.0,
        m[(0, 1)] / 2.0,
        m[(0, 2)] / 2.0,
    );
    let eig = m.complex_eigenvalues();
    let mut best: Option<Vector3<f64>> = None;
    for ev in eig.iter() {
        if ev.im.abs() > 1e-9 * ev.re.abs().max(1.0) {
            continue;
        }
        let a = m - Matrix3::identity() * ev.re;
        // Null vector of a rank-2 matrix: the largest cross product of two of its rows.
        let rows = [a.row(0).transpose(), a.row(1).transpose(), a.row(2).transpose()];
        let v = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])]
            .into_iter()
            .fold(Vector3::zeros(), |m: Vector3<f64>, c| if c.norm() > m.norm() { c } else { m });
        if v.norm() == 0.0 {
            continue;
        }
        if 4.0 * v[0] * v[2] - v[1] * v[1] > 0.0 {
            best = Some(v);
        }
    }
    let a1 = best.ok_or(GeometryError::Degenerate(n))?;
    let a2 = t * a1;
    let (a, b, c, d, e, f) = (a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]);
    // Conic → centre, axes, angle (in the normalised frame, then back to pixels).
    let den = b * b - 4.0 * a * c;
    let x0 = (2.0 * c * d - b * e) / den;
    let y0 = (2.0 * a * e - b * d) / den;
    let g = a * x0 * x0 + b * x0 * y0 + c * y0 * y0 + d * x0 + e * y0 + f;
    let root = ((a - c).powi(2) + b * b).sqrt();
    let (l1, l2) = ((a + c - root) / 2.0, (a + c + root) / 2.0);
    if !(g / l1 < 0.0 && g / l2 < 0.0) {
        return Err(GeometryError::Degenerate(n));
    }
    let semi_major = (-g / l1).sqrt();
    let semi_minor = (-g / l2).sqrt();
    // The major axis is along the eigenvector of the quadratic form's smaller eigenvalue l1.
    let angle =
        if b.abs() < 1e-15 { if a <= c { 0.0 } else { std::f64::consts::FRAC_PI_2 } } else { (l1 - a).atan2(b / 2.0) };
    let mut deg = angle.to_degrees();
    while deg <= -90.0 {
        deg += 180.0;
    }
    while deg > 90.0 {
        deg -= 180.0;
    }
    Ok(Ellipse {
        cx: x0 * s + mx,
        cy: y0 * s + my,
        major: 2.0 * semi_major * s,
        minor: 2.0 * semi_minor * s,
        angle_deg: deg,
    })
}

/// Everything measured on one mask.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MaskGeometry {
    /// Minimum enclosing circle of the largest component's pixel centres (`None`: empty mask).
    pub mec: Option<Circle>,
    /// Least-squares ellipse of its boundary (`None`: empty or degenerate).
    pub ellipse: Option<Ellipse>,
    /// Pixels in the largest component.
    pub area_px: usize,
}

/// Measures the largest component of `mask` (pixels ≥ `threshold`).
pub fn measure(mask: &[u8], width: usize, height: usize, threshold: u8) -> Result<MaskGeometry, GeometryError> {
    let region = largest_component(mask, width, height, threshold)?;
    let boundary = boundary_points(&region, width, height);
    Ok(MaskGeometry {
        mec: min_enclosing_circle(&edge_pixel_centres(&region, width, height)),
        ellipse: fit_ellipse(&boundary).ok(),
        area_px: region.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn raster_ellipse(w: usize, h: usize, e: &Ellipse) -> Vec<u8> {
        let (s, c) = e.angle_deg.to_radians().sin_cos();
        (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 - e.cx, (i / w) as f64 - e.cy);
                let (u, v) = (x * c + y * s, -x * s + y * c);
                let q = (u / (e.major / 2.0)).powi(2) + (v / (e.minor / 2.0)).powi(2);
                if q <= 1.0 { 255 } else { 0 }
            })
            .collect()
    }

    /// The smallest of all circles through 2 or 3 of the points that contain every point.
    fn brute_force_mec(p: &[Point]) -> f64 {
        let mut best = f64::INFINITY;
        for i in 0..p.len() {
            for j in i + 1..p.len() {
                let c = Circle::from_two(&p[i], &p[j]);
                if p.iter().all(|q| c.contains(q)) {
                    best = best.min(c.r);
                }
                for k in j + 1..p.len() {
                    if let Some(c) = Circle::from_three(&p[i], &p[j], &p[k])
                        && p.iter().all(|q| c.contains(q))
                    {
                        best = best.min(c.r);
                    }
                }
            }
        }
        best
    }

    proptest! {
        #[test]
        fn mec_contains_every_point_and_is_minimal(pts in prop::collection::vec((-100.0f64..100.0, -100.0f64..100.0), 2..14)) {
            let p: Vec<Point> = pts.iter().map(|(x, y)| [*x, *y]).collect();
            let c = min_enclosing_circle(&p).unwrap();
            for q in &p {
                prop_assert!(c.contains(q), "{q:?} outside {c:?}");
            }
            let best = brute_force_mec(&p);
            prop_assert!((c.r - best).abs() <= 1e-7 * best.max(1.0), "Welzl {} vs brute force {}", c.r, best);
        }

        #[test]
        fn ellipse_fit_recovers_rasterised_axes_within_1_percent(
            cx in 90.0f64..110.0, cy in 90.0f64..110.0, a in 30.0f64..80.0, ratio in 0.45f64..1.0, angle in -89.0f64..89.0,
        ) {
            let truth = Ellipse { cx, cy, major: 2.0 * a, minor: 2.0 * a * ratio, angle_deg: angle };
            let mask = raster_ellipse(200, 200, &truth);
            let g = measure(&mask, 200, 200, 128).unwrap();
            let e = g.ellipse.unwrap();
            prop_assert!((e.major / truth.major - 1.0).abs() < 0.01, "major {} vs {}", e.major, truth.major);
            prop_assert!((e.minor / truth.minor - 1.0).abs() < 0.01, "minor {} vs {}", e.minor, truth.minor);
            prop_assert!((e.cx - cx).abs() < 0.3 && (e.cy - cy).abs() < 0.3);
            if ratio < 0.9 {
                let d = (e.angle_deg - angle).rem_euclid(180.0);
                prop_assert!(d.min(180.0 - d) < 1.5, "angle {} vs {}", e.angle_deg, angle);
            }
        }
    }

    #[test]
    fn mec_of_a_rasterised_disc_is_its_radius() {
        let truth = Ellipse { cx: 64.3, cy: 60.7, major: 50.0, minor: 50.0, angle_deg: 0.0 };
        let g = measure(&raster_ellipse(128, 128, &truth), 128, 128, 128).unwrap();
        let c = g.mec.unwrap();
        assert!((c.r - 25.0).abs() < 0.6, "{c:?}");
        assert!((c.cx - 64.3).abs() < 0.5 && (c.cy - 60.7).abs() < 0.5);
        assert!((g.area_px as f64 - std::f64::consts::PI * 625.0).abs() < 40.0);
    }

    #[test]
    fn largest_component_wins_and_bad_sizes_are_errors() {
        let mut m = vec![0u8; 20 * 10];
        for x in 1..3 {
            m[2 * 20 + x] = 255;
        }
        for y in 4..9 {
            for x in 8..15 {
                m[y * 20 + x] = 200;
            }
        }
        let g = measure(&m, 20, 10, 128).unwrap();
        assert_eq!(g.area_px, 35);
        let c = g.mec.unwrap();
        assert!((c.cx - 11.0).abs() < 1e-9 && (c.cy - 6.0).abs() < 1e-9, "pixel centres at integers: {c:?}");
        assert_eq!(measure(&m, 20, 11, 128), Err(GeometryError::Size { len: 200, width: 20, height: 11 }));
        let empty = measure(&[0; 100], 10, 10, 128).unwrap();
        assert_eq!((empty.mec, empty.ellipse, empty.area_px), (None, None, 0));
        // A one-pixel line has no ellipse but still a circle.
        let mut line = vec![0u8; 100];
        line[55] = 255;
        let g = measure(&line, 10, 10, 128).unwrap();
        assert!(g.mec.is_some() && g.ellipse.is_none());
    }
}
