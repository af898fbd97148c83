//! The ground: a smooth height field that follows the driven path's height.
//!
//! Heights live on a regular grid (bilinear between nodes) built by Gaussian-weighted
//! splatting of the road height under each path sample, then filled outwards from the
//! road. Rays are intersected by Newton's method on `z(t) - h(x(t), y(t))`, which
//! converges in two or three steps on a surface this smooth, to 0.1 mm.

/// Bilinear height field over `[x0, x0 + nx cell] x [y0, y0 + ny cell]`.
pub struct Ground {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    h: Vec<f64>,
}

impl Ground {
    /// `road` holds (x, y, road height) samples; `margin` metres around them are covered.
    pub fn new(road: &[[f64; 3]], cell: f64, margin: f64, sigma: f64) -> Ground {
        let (mut xmin, mut ymin, mut xmax, mut ymax) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in road {
            xmin = xmin.min(p[0]);
            ymin = ymin.min(p[1]);
            xmax = xmax.max(p[0]);
            ymax = ymax.max(p[1]);
        }
        let x0 = xmin - margin;
        let y0 = ymin - margin;
        let nx = ((xmax - xmin + 2.0 * margin) / cell).ceil() as usize + 2;
        let ny = ((ymax - ymin + 2.0 * margin) / cell).ceil() as usize + 2;
        let mut w = vec![0.0f64; nx * ny];
        let mut wh = vec![0.0f64; nx * ny];
        let reach = (3.0 * sigma / cell).ceil() as isize;
        let mut last: Option<[f64; 3]> = None;
        for p in road {
            // Splat about every 2 m of road.
            if last.is_some_and(|q| (p[0] - q[0]).hypot(p[1] - q[1]) < 2.0) {
                continue;
            }
            last = Some(*p);
            let ci = ((p[0] - x0) / cell).round() as isize;
            let cj = ((p[1] - y0) / cell).round() as isize;
            for j in (cj - reach).max(0)..(cj + reach + 1).min(ny as isize) {
                for i in (ci - reach).max(0)..(ci + reach + 1).min(nx as isize) {
                    let gx = x0 + i as f64 * cell;
                    let gy = y0 + j as f64 * cell;
                    let d2 = (gx - p[0]).powi(2) + (gy - p[1]).powi(2);
                    let k = (-d2 / (2.0 * sigma * sigma)).exp();
                    let idx = j as usize * nx + i as usize;
                    w[idx] += k;
                    wh[idx] += k * p[2];
                }
            }
        }
        let mut h = vec![f64::NAN; nx * ny];
        for i in 0..h.len() {
            if w[i] > 1e-3 {
                h[i] = wh[i] / w[i];
            }
        }
        // Fill the rest outwards (flat continuation of the nearest road height).
        let mut filled = h.iter().filter(|v| !v.is_nan()).count();
        while filled < h.len() {
            let prev = h.clone();
            let before = filled;
            for j in 0..ny {
                for i in 0..nx {
                    if !prev[j * nx + i].is_nan() {
                        continue;
                    }
                    let (mut s, mut n) = (0.0, 0);
                    for (di, dj) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
                        let (a, b) = (i as isize + di, j as isize + dj);
                        if a >= 0 && b >= 0 && (a as usize) < nx && (b as usize) < ny {
                            let v = prev[b as usize * nx + a as usize];
                            if !v.is_nan() {
                                s += v;
                                n += 1;
                            }
                        }
                    }
                    if n > 0 {
                        h[j * nx + i] = s / n as f64;
                        filled += 1;
                    }
                }
            }
            if filled == before {
                // No road samples at all: flat ground.
                h.iter_mut().for_each(|v| *v = 0.0);
                break;
            }
        }
        Ground {
            x0,
            y0,
            cell,
            nx,
            ny,
            h,
        }
    }

    /// Height and gradient at (x, y); clamped to the grid's border outside it.
    #[inline]
    pub fn height_grad(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let fx = ((x - self.x0) / self.cell).clamp(0.0, (self.nx - 1) as f64 - 1e-9);
        let fy = ((y - self.y0) / self.cell).clamp(0.0, (self.ny - 1) as f64 - 1e-9);
        let i = fx as usize;
        let j = fy as usize;
        let u = fx - i as f64;
        let v = fy - j as f64;
        let k = j * self.nx + i;
        let h00 = self.h[k];
        let h10 = self.h[k + 1];
        let h01 = self.h[k + self.nx];
        let h11 = self.h[k + self.nx + 1];
        let a = h00 + u * (h10 - h00);
        let b = h01 + u * (h11 - h01);
        let h = a + v * (b - a);
        let gx = ((h10 - h00) + v * ((h11 - h01) - (h10 - h00))) / self.cell;
        let gy = (b - a) / self.cell;
        (h, gx, gy)
    }

    /// Ground height (m) at (x, y), clamped to the grid's border outside it.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        self.height_grad(x, y).0
    }

    /// First intersection of the ray `o + t d` (world, `d` unit) with the ground for
    /// `t < t_max`, by Newton's method from the tangent-plane guess. Returns the distance
    /// and |cos| of the incidence angle.
    #[inline]
    pub fn intersect(&self, o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<(f64, f64)> {
        let f = |t: f64| {
            let (h, gx, gy) = self.height_grad(o[0] + t * d[0], o[1] + t * d[1]);
            (o[2] + t * d[2] - h, d[2] - gx * d[0] - gy * d[1])
        };
        let (f0, df0) = f(0.0);
        if f0 <= 0.0 || df0 >= -1e-6 {
            return None;
        }
        if t_max.is_finite() && f(t_max).0 > 0.0 {
            // Still above the ground where the ray ends (on a wall): no earlier crossing
            // on a surface this smooth.
            return None;
        }
        let mut t = -f0 / df0;
        if t > t_max * 1.5 + 10.0 {
            return None;
        }
        for _ in 0..12 {
            let (ft, dft) = f(t);
            if ft.abs() < 1e-4 {
                if !(t > 0.0 && t < t_max) {
                    return None;
                }
                // dft = d . (-gx, -gy, 1): the normal's dot product, unnormalised.
                let (_, gx, gy) = self.height_grad(o[0] + t * d[0], o[1] + t * d[1]);
                let cos = dft.abs() / (gx * gx + gy * gy + 1.0).sqrt();
                return Some((t, cos));
            }
            if dft >= -1e-6 {
                return None;
            }
            t -= ft / dft;
            if !(0.0..=t_max * 1.5 + 10.0).contains(&t) {
                return None;
            }
        }
        None
    }
}
