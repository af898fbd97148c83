//! Ray casting one sweep into a beam x azimuth range image.
//!
//! Instead of tracing every ray through the scene, each primitive near the sensor is
//! projected into the range image: a conservative beam/column rectangle is computed from
//! its bounding box in the sensor frame, and only the rays in that rectangle are tested,
//! exactly, against the primitive (z-buffer on the range). Primitives are drawn nearest
//! first and a ray already closer than a primitive's nearest possible point skips it, so
//! hidden buildings cost one compare a pixel. The ground is intersected last, only where
//! it can be in front of what was hit.

use nalgebra::Isometry3;

use super::scene::Scene;
use super::sensor::RangeImage;
use super::shapes::{Material, Prim};

/// Where a primitive lands in the range image, and its ray transform.
#[derive(Clone, Copy)]
struct Setup {
    /// Lower bound of the distance from the sensor to the primitive (m).
    key: f32,
    /// Index into the static primitives, or `DYNAMIC | i` into the moving ones.
    id: u32,
    /// Sensor-frame direction -> primitive-frame direction (row major).
    m: [[f32; 3]; 3],
    /// Sensor origin in the primitive frame.
    o: [f32; 3],
    b0: u16,
    b1: u16,
    c0: u16,
    ncols: u16,
    /// cos / sin of the primitive's yaw and its centre (world), for rays from a moving
    /// sensor.
    yaw_cs: [f32; 2],
    center: [f64; 3],
}

const DYNAMIC: u32 = 1 << 31;

/// Where the rays of a sweep start and point, in the world and in a primitive's frame.
trait Rays {
    /// Origin and direction of pixel `p` (column `c`) in the frame of the primitive `s`.
    fn local(&self, s: &Setup, p: usize, c: usize) -> ([f32; 3], [f32; 3]);
    /// Origin and direction of pixel `p` (column `c`) in the world.
    fn world(&self, p: usize, c: usize) -> ([f64; 3], [f64; 3]);
}

/// Every ray from one sensor pose (a motion-compensated sweep).
struct Still<'a> {
    dirs: &'a [[f32; 3]],
    rs: [[f64; 3]; 3],
    origin: [f64; 3],
}

impl Rays for Still<'_> {
    #[inline]
    fn local(&self, s: &Setup, p: usize, _c: usize) -> ([f32; 3], [f32; 3]) {
        let (m, d) = (&s.m, self.dirs[p]);
        let dl = [
            m[0][0] * d[0] + m[0][1] * d[1] + m[0][2] * d[2],
            m[1][0] * d[0] + m[1][1] * d[1] + m[1][2] * d[2],
            m[2][0] * d[0] + m[2][1] * d[1] + m[2][2] * d[2],
        ];
        (s.o, dl)
    }

    #[inline]
    fn world(&self, p: usize, _c: usize) -> ([f64; 3], [f64; 3]) {
        let d = self.dirs[p];
        let d = [d[0] as f64, d[1] as f64, d[2] as f64];
        let r = &self.rs;
        let dw = [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ];
        (self.origin, dw)
    }
}

/// Each column's rays from the sensor pose at its firing time (a raw sweep).
struct Moving<'a> {
    /// World direction per pixel.
    wdirs: &'a [[f64; 3]],
    /// World origin per column.
    origins: &'a [[f64; 3]],
}

impl Rays for Moving<'_> {
    #[inline]
    fn local(&self, s: &Setup, p: usize, c: usize) -> ([f32; 3], [f32; 3]) {
        let ([cy, sy], o, d) = (s.yaw_cs, self.origins[c], self.wdirs[p]);
        let rel = [
            (o[0] - s.center[0]) as f32,
            (o[1] - s.center[1]) as f32,
            (o[2] - s.center[2]) as f32,
        ];
        let d = [d[0] as f32, d[1] as f32, d[2] as f32];
        (
            [
                cy * rel[0] + sy * rel[1],
                -sy * rel[0] + cy * rel[1],
                rel[2],
            ],
            [cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]],
        )
    }

    #[inline]
    fn world(&self, p: usize, c: usize) -> ([f64; 3], [f64; 3]) {
        (self.origins[c], self.wdirs[p])
    }
}

/// Reusable per-sweep buffers (sized once, from the sensor).
pub struct Renderer {
    /// The range image the sensor's rays come from.
    pub img: RangeImage,
    /// Range per pixel (`INFINITY` = no return).
    pub depth: Vec<f32>,
    /// |cos| of the incidence angle per pixel.
    pub cos: Vec<f32>,
    /// `Material as u8` per pixel.
    pub mat: Vec<u8>,
    setups: Vec<Setup>,
    moving: Vec<Prim>,
    /// World ray direction per pixel and origin per column, for a moving sensor.
    wdirs: Vec<[f64; 3]>,
    origins: Vec<[f64; 3]>,
    rots: Vec<[[f64; 3]; 3]>,
}

impl Renderer {
    /// A renderer for the rays of `img`, its per-pixel buffers allocated once.
    pub fn new(img: RangeImage) -> Renderer {
        let n = img.dirs.len();
        Renderer {
            depth: vec![f32::INFINITY; n],
            cos: vec![0.0; n],
            mat: vec![0; n],
            setups: Vec::with_capacity(16_384),
            moving: Vec::with_capacity(256),
            wdirs: Vec::with_capacity(n),
            origins: Vec::with_capacity(img.cols),
            rots: Vec::with_capacity(img.cols),
            img,
        }
    }

    /// Fills the range image for the sensor at world pose `pose` at time `t` (s): every
    /// ray from the one pose (a motion-compensated sweep).
    pub fn render(&mut self, scene: &Scene, pose: &Isometry3<f64>, t: f64, max_range: f64) {
        let (rs, origin) = rows(pose);
        self.collect(scene, pose, t, max_range, 0.0, 0.0);
        let img = std::mem::replace(&mut self.img, RangeImage::empty());
        let rays = Still {
            dirs: &img.dirs,
            rs,
            origin,
        };
        self.trace(scene, &img, &rays, max_range);
        self.img = img;
    }

    /// Fills the range image of a raw sweep: column `c` is cast from `column_pose(c)`, the
    /// sensor's world pose at its firing time; `mid` is the pose at the stamp (the moving
    /// cars are placed at time `t`).
    pub fn render_moving(
        &mut self,
        scene: &Scene,
        mid: &Isometry3<f64>,
        column_pose: impl Fn(usize) -> Isometry3<f64>,
        t: f64,
        max_range: f64,
    ) {
        let cols = self.img.cols;
        self.origins.clear();
        self.rots.clear();
        self.wdirs.clear();
        let (mut shift, mut turn) = (0.0f64, 0.0f64);
        for c in 0..cols {
            let p = column_pose(c);
            shift = shift.max((p.translation.vector - mid.translation.vector).norm());
            turn = turn.max(p.rotation.angle_to(&mid.rotation));
            let (r, o) = rows(&p);
            self.rots.push(r);
            self.origins.push(o);
        }
        for (k, d) in self.img.dirs.iter().enumerate() {
            let r = &self.rots[k % cols];
            let d = [d[0] as f64, d[1] as f64, d[2] as f64];
            self.wdirs.push([
                r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
                r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
                r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
            ]);
        }
        self.collect(scene, mid, t, max_range, shift, turn);
        let img = std::mem::replace(&mut self.img, RangeImage::empty());
        let (wdirs, origins) = (
            std::mem::take(&mut self.wdirs),
            std::mem::take(&mut self.origins),
        );
        let rays = Moving {
            wdirs: &wdirs,
            origins: &origins,
        };
        self.trace(scene, &img, &rays, max_range);
        (self.wdirs, self.origins) = (wdirs, origins);
        self.img = img;
    }

    /// The primitives near the sensor at `pose` with their image rectangles, nearest
    /// first. A sensor that moves up to `shift` m and turns up to `turn` rad from `pose`
    /// during the sweep widens each rectangle by the angle that motion can move it.
    fn collect(
        &mut self,
        scene: &Scene,
        pose: &Isometry3<f64>,
        t: f64,
        max_range: f64,
        shift: f64,
        turn: f64,
    ) {
        let (rs_arr, origin) = rows(pose);
        self.setups.clear();
        self.moving.clear();
        scene.moving_cars_at(t, &mut self.moving);
        let img = &self.img;
        let setups = &mut self.setups;
        let reach = max_range + shift;
        let mut add = |s: Option<Setup>| {
            if let Some(s) = s {
                setups.push(widen(s, img, shift, turn));
            }
        };
        scene.for_each_near([origin[0], origin[1]], reach, |id| {
            add(setup(
                &scene.prims[id as usize],
                id,
                &rs_arr,
                origin,
                img,
                reach,
            ));
        });
        for (i, p) in self.moving.iter().enumerate() {
            add(setup(p, DYNAMIC | i as u32, &rs_arr, origin, img, reach));
        }
        // Nearest first; ties broken by id so the order is fixed.
        setups.sort_unstable_by(|a, b| a.key.total_cmp(&b.key).then(a.id.cmp(&b.id)));
    }

    /// Casts the rays against the collected primitives (z-buffer on the range), then the
    /// ground where it is in front of what was hit.
    fn trace(&mut self, scene: &Scene, img: &RangeImage, rays: &impl Rays, max_range: f64) {
        self.depth.fill(f32::INFINITY);
        let cols = img.cols;
        for s in self.setups.iter() {
            let prim = if s.id & DYNAMIC != 0 {
                &self.moving[(s.id & !DYNAMIC) as usize]
            } else {
                &scene.prims[s.id as usize]
            };
            for b in s.b0 as usize..s.b1 as usize {
                let row = b * cols;
                let mut c = s.c0 as usize;
                for _ in 0..s.ncols {
                    let (p, col) = (row + c, c);
                    c += 1;
                    if c == cols {
                        c = 0;
                    }
                    if self.depth[p] <= s.key {
                        continue;
                    }
                    let (o, dl) = rays.local(s, p, col);
                    if let Some(h) = prim.intersect_local(o, dl)
                        && h.t < self.depth[p]
                    {
                        self.depth[p] = h.t;
                        self.cos[p] = h.cos;
                        self.mat[p] = h.material as u8;
                    }
                }
            }
        }

        let range_cap = max_range * 1.02;
        for p in 0..img.dirs.len() {
            let (origin, dw) = rays.world(p, p % cols);
            // Rays climbing faster than any road cannot meet the ground.
            if dw[2] > 0.15 {
                continue;
            }
            let t_max = (self.depth[p] as f64).min(range_cap);
            if let Some((t, cos)) = scene.ground.intersect(origin, dw, t_max) {
                self.depth[p] = t as f32;
                self.cos[p] = cos as f32;
                self.mat[p] = Material::Asphalt as u8;
            }
        }
    }
}

/// Rotation rows and origin of a pose.
fn rows(pose: &Isometry3<f64>) -> ([[f64; 3]; 3], [f64; 3]) {
    let r = pose.rotation.to_rotation_matrix();
    let rs = r.matrix();
    let o = pose.translation.vector;
    (
        [
            [rs[(0, 0)], rs[(0, 1)], rs[(0, 2)]],
            [rs[(1, 0)], rs[(1, 1)], rs[(1, 2)]],
            [rs[(2, 0)], rs[(2, 1)], rs[(2, 2)]],
        ],
        [o.x, o.y, o.z],
    )
}

/// `s` widened for a sensor that moves up to `shift` m and turns up to `turn` rad from
/// the pose it was set up from: by the angle the primitive's nearest point can move in
/// the image, in columns and beams; its range bound drops by `shift`. Near primitives
/// (within `2 shift`) get every column and beam.
fn widen(mut s: Setup, img: &RangeImage, shift: f64, turn: f64) -> Setup {
    if shift == 0.0 && turn == 0.0 {
        return s;
    }
    let r = s.key as f64;
    let full = r <= 2.0 * shift;
    let delta = if full {
        std::f64::consts::PI
    } else {
        (shift / (r - shift)).atan() + turn
    };
    let cols = img.cols;
    let extra = (delta * cols as f64 / std::f64::consts::TAU).ceil() as usize + 1;
    if full || s.ncols as usize + 2 * extra >= cols {
        s.c0 = 0;
        s.ncols = cols as u16;
    } else {
        s.c0 = ((s.c0 as usize + cols - extra) % cols) as u16;
        s.ncols += 2 * extra as u16;
    }
    let hi = img.elev[s.b0 as usize] as f64 + delta;
    let lo = img.elev[s.b1 as usize - 1] as f64 - delta;
    let (b0, b1) = img.beam_range(lo as f32, hi as f32);
    (s.b0, s.b1) = (b0 as u16, b1 as u16);
    s.key = (r - shift).max(0.0) as f32;
    s
}

/// Projects a primitive's bounding box into the range image. `None` when it is out of
/// range or outside every beam.
fn setup(
    prim: &Prim,
    id: u32,
    rs: &[[f64; 3]; 3],
    o: [f64; 3],
    img: &RangeImage,
    max_range: f64,
) -> Option<Setup> {
    let (sy, cy) = prim.yaw.sin_cos();
    // R_p^T rows.
    let rpt = [[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]];
    let mut m = [[0.0f64; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| rpt[i][k] * rs[k][j]).sum();
        }
    }
    let rel = [
        o[0] - prim.center[0],
        o[1] - prim.center[1],
        o[2] - prim.center[2],
    ];
    let ol = [
        rpt[0][0] * rel[0] + rpt[0][1] * rel[1],
        rpt[1][0] * rel[0] + rpt[1][1] * rel[1],
        rel[2],
    ];
    let h = prim.half.map(|v| v as f64);

    // Corners in the sensor frame: p_s = M^T (q - o_l).
    let mut cs = [[0.0f64; 3]; 8];
    for (k, c) in cs.iter_mut().enumerate() {
        let q = [
            if k & 1 != 0 { h[0] } else { -h[0] } - ol[0],
            if k & 2 != 0 { h[1] } else { -h[1] } - ol[1],
            if k & 4 != 0 { h[2] } else { -h[2] } - ol[2],
        ];
        for j in 0..3 {
            c[j] = m[0][j] * q[0] + m[1][j] * q[1] + m[2][j] * q[2];
        }
    }
    let mut r_min = f64::INFINITY;
    let mut r_max = 0.0f64;
    let (mut z_lo, mut z_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for c in &cs {
        r_max = r_max.max(c[0].hypot(c[1]));
        z_lo = z_lo.min(c[2]);
        z_hi = z_hi.max(c[2]);
    }
    // The sensor's vertical axis through the box: every azimuth sees it.
    let axis = [m[0][2], m[1][2], m[2][2]];
    let around = line_hits_box(ol, axis, h);
    if around {
        r_min = 0.0;
    } else {
        for i in 0..8 {
            for bit in [1, 2, 4] {
                if i & bit == 0 {
                    let (a, b) = (cs[i], cs[i | bit]);
                    r_min = r_min.min(seg_dist(a, b));
                }
            }
        }
    }
    if r_min > max_range {
        return None;
    }
    let e_hi = z_hi.atan2(if z_hi >= 0.0 { r_min } else { r_max }) + 1e-4;
    let e_lo = z_lo.atan2(if z_lo <= 0.0 { r_min } else { r_max }) - 1e-4;
    let (b0, b1) = img.beam_range(e_lo as f32, e_hi as f32);
    if b0 >= b1 {
        return None;
    }
    let n = img.cols;
    let (c0, ncols) = if around {
        (0, n)
    } else {
        let a_ref = cs[0][1].atan2(cs[0][0]);
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for c in &cs[1..] {
            let mut d = c[1].atan2(c[0]) - a_ref;
            if d > std::f64::consts::PI {
                d -= std::f64::consts::TAU;
            } else if d < -std::f64::consts::PI {
                d += std::f64::consts::TAU;
            }
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let scale = n as f64 / std::f64::consts::TAU;
        let first = ((a_ref + lo) * scale).ceil() as i64 - 1;
        let last = ((a_ref + hi) * scale).floor() as i64 + 1;
        let count = ((last - first + 1) as usize).min(n);
        (first.rem_euclid(n as i64) as usize, count)
    };
    let mf = m.map(|r| r.map(|v| v as f32));
    Some(Setup {
        key: r_min as f32,
        id,
        m: mf,
        o: ol.map(|v| v as f32),
        b0: b0 as u16,
        b1: b1 as u16,
        c0: c0 as u16,
        ncols: ncols as u16,
        yaw_cs: [cy as f32, sy as f32],
        center: prim.center,
    })
}

/// Whether the infinite line `o + u a` meets the box `[-h, h]`.
fn line_hits_box(o: [f64; 3], a: [f64; 3], h: [f64; 3]) -> bool {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if a[k].abs() < 1e-12 {
            if o[k].abs() > h[k] {
                return false;
            }
        } else {
            let t0 = (-h[k] - o[k]) / a[k];
            let t1 = (h[k] - o[k]) / a[k];
            lo = lo.max(t0.min(t1));
            hi = hi.min(t0.max(t1));
        }
    }
    lo <= hi
}

/// Distance from the origin to the xy projection of segment `a`-`b`.
fn seg_dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let u = if l2 > 0.0 {
        (-(a[0] * dx + a[1] * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a[0] + u * dx).hypot(a[1] + u * dy)
}
