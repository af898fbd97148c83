//! Scene primitives and their exact ray intersections.
//!
//! Every primitive is upright (rotated about the world z axis only), which is what streets
//! are made of: boxes (buildings, car bodies, rails, signs), boxes with a grid of recessed
//! windows on their road-facing side (facades), vertical cylinders (poles, trunks) and
//! ellipsoids (tree crowns, several overlapping ones make an irregular crown).
//! Intersections run in the primitive's local frame (centre at the origin, x along the
//! primitive, z up) in f32: local coordinates stay below a few hundred metres, where f32
//! resolves well under a millimetre.

/// What a surface is made of: sets reflectance, extra noise and dropout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Material {
    /// Road surface.
    Asphalt = 0,
    /// Building walls.
    Facade = 1,
    /// Windows (and the backs of window recesses).
    Glass = 2,
    /// Car bodies.
    CarPaint = 3,
    /// Bare metal (poles, rails).
    Metal = 4,
    /// Tree crowns, hedges and bushes.
    Foliage = 5,
    /// Tree trunks.
    Bark = 6,
    /// Sign faces (retroreflective).
    Sign = 7,
    /// Concrete structures.
    Concrete = 8,
    /// Car tyres.
    Tyre = 9,
    /// Road marking paint.
    Paint = 10,
}

impl Material {
    /// Diffuse albedo in [0, 1] (the KITTI reflectance scale).
    pub fn albedo(self) -> f32 {
        match self {
            Material::Asphalt => 0.18,
            Material::Facade => 0.35,
            Material::Glass => 0.06,
            Material::CarPaint => 0.45,
            Material::Metal => 0.5,
            Material::Foliage => 0.28,
            Material::Bark => 0.22,
            Material::Sign => 0.95,
            Material::Concrete => 0.3,
            Material::Tyre => 0.05,
            Material::Paint => 0.8,
        }
    }
    /// Weight of the incidence cosine in the returned intensity (the rest is independent
    /// of incidence): road paint carries glass beads that retroreflect, so lane markings
    /// stay bright at the grazing angles the ground is seen at.
    pub fn incidence_weight(self) -> f32 {
        match self {
            Material::Paint => 0.1,
            _ => 0.75,
        }
    }
    /// Extra dropout probability of a return on this material (glass lets the beam
    /// through, foliage scatters it).
    pub fn dropout(self) -> f32 {
        match self {
            Material::Glass => 0.5,
            Material::Foliage => 0.08,
            Material::Tyre => 0.1,
            _ => 0.0,
        }
    }
    /// Extra range noise (m, sigma) on top of the sensor's: foliage is porous.
    pub fn extra_noise(self) -> f32 {
        match self {
            Material::Foliage => 0.03,
            _ => 0.0,
        }
    }
    /// The material of a `Material as u8` code (an unknown code reads as [`Material::Tyre`]).
    pub fn from_u8(v: u8) -> Material {
        match v {
            0 => Material::Asphalt,
            1 => Material::Facade,
            2 => Material::Glass,
            3 => Material::CarPaint,
            4 => Material::Metal,
            5 => Material::Foliage,
            6 => Material::Bark,
            7 => Material::Sign,
            8 => Material::Concrete,
            10 => Material::Paint,
            _ => Material::Tyre,
        }
    }
}

/// A grid of rectangular window recesses on the local `-y` face of a box (the face
/// towards the road). Window `(k, m)` spans `x in [u0 + k pu, u0 + k pu + wu]`,
/// `z in [v0 + m pv, v0 + m pv + hv]` and is `depth` deep; its back is glass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Windows {
    /// Local x (m) of the first column's left edge.
    pub u0: f32,
    /// Column pitch along x (m).
    pub pu: f32,
    /// Window width (m).
    pub wu: f32,
    /// Window columns.
    pub cols: u16,
    /// Local z (m) of the first row's bottom edge.
    pub v0: f32,
    /// Row pitch along z (m).
    pub pv: f32,
    /// Window height (m).
    pub hv: f32,
    /// Window rows.
    pub rows: u16,
    /// Depth of the recess (m).
    pub depth: f32,
    /// Per-building hash salt: some windows are missing (bricked up, open doors).
    pub salt: u32,
}

#[derive(Clone, Copy, Debug, PartialEq)]
/// The form of a primitive, in its local frame (centre at the origin, x along the primitive, z up).
pub enum Shape {
    /// Box with half extents `half`.
    Cuboid,
    /// Box whose `-y` face carries recessed windows.
    Facade(Windows),
    /// Vertical cylinder: radius `half[0]`, half height `half[2]`.
    Cylinder,
    /// Ellipsoid with semi-axes `half`.
    Ellipsoid,
}

/// One upright primitive in world coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prim {
    /// The primitive's form.
    pub shape: Shape,
    /// Centre (world, metres).
    pub center: [f64; 3],
    /// Rotation about world z (rad): local x = (cos, sin, 0).
    pub yaw: f64,
    /// Half extents of the local bounding box (box half sizes, cylinder r r h/2,
    /// ellipsoid semi-axes).
    pub half: [f32; 3],
    /// What the surface is made of.
    pub material: Material,
}

/// A ray hit: distance along the (unit) ray, |cos| of the incidence angle, material.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the ray (m).
    pub t: f32,
    /// |cos| of the incidence angle.
    pub cos: f32,
    /// The material hit.
    pub material: Material,
}

impl Prim {
    /// A box centred at `center` (m, world), turned by `yaw` (rad) about z, with half extents
    /// `half` (m).
    pub fn cuboid(center: [f64; 3], yaw: f64, half: [f64; 3], material: Material) -> Prim {
        Prim {
            shape: Shape::Cuboid,
            center,
            yaw,
            half: half.map(|h| h as f32),
            material,
        }
    }

    /// Radius of the footprint's circumscribed circle (m).
    pub fn footprint_radius(&self) -> f64 {
        let [hx, hy, _] = self.half;
        ((hx * hx + hy * hy) as f64).sqrt()
    }

    /// Corners of the footprint rectangle (world xy), counter-clockwise.
    pub fn footprint(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw.sin_cos();
        let [hx, hy, _] = self.half.map(|h| h as f64);
        let corner = |a: f64, b: f64| {
            [
                self.center[0] + c * a - s * b,
                self.center[1] + s * a + c * b,
            ]
        };
        [
            corner(-hx, -hy),
            corner(hx, -hy),
            corner(hx, hy),
            corner(-hx, hy),
        ]
    }

    /// Distance (m) from a world xy point to the footprint (0 inside). Cylinders and
    /// ellipsoids use their true round footprint.
    pub fn footprint_distance(&self, p: [f64; 2]) -> f64 {
        let (s, c) = self.yaw.sin_cos();
        let dx = p[0] - self.center[0];
        let dy = p[1] - self.center[1];
        let lx = c * dx + s * dy;
        let ly = -s * dx + c * dy;
        match self.shape {
            Shape::Cylinder => ((lx * lx + ly * ly).sqrt() - self.half[0] as f64).max(0.0),
            Shape::Ellipsoid => {
                // Conservative: distance to the circle of the larger semi-axis.
                let r = self.half[0].max(self.half[1]) as f64;
                ((lx * lx + ly * ly).sqrt() - r).max(0.0)
            }
            _ => {
                let ex = (lx.abs() - self.half[0] as f64).max(0.0);
                let ey = (ly.abs() - self.half[1] as f64).max(0.0);
                (ex * ex + ey * ey).sqrt()
            }
        }
    }

    /// World z range.
    pub fn z_range(&self) -> (f64, f64) {
        let h = self.half[2] as f64;
        (self.center[2] - h, self.center[2] + h)
    }

    /// Exact first intersection of the ray `o + t d` (local frame, `d` unit) with t > 0.
    #[inline]
    pub fn intersect_local(&self, o: [f32; 3], d: [f32; 3]) -> Option<Hit> {
        match self.shape {
            Shape::Cuboid => box_hit(o, d, self.half).map(|(t, axis)| Hit {
                t,
                cos: d[axis].abs(),
                material: self.material,
            }),
            Shape::Facade(w) => self.facade_hit(o, d, &w),
            Shape::Cylinder => cylinder_hit(o, d, self.half[0], self.half[2], self.material),
            Shape::Ellipsoid => ellipsoid_hit(o, d, self.half, self.material),
        }
    }

    fn facade_hit(&self, o: [f32; 3], d: [f32; 3], w: &Windows) -> Option<Hit> {
        let (t, axis) = box_hit(o, d, self.half)?;
        let front = axis == 1 && d[1] > 0.0;
        if front {
            let x = o[0] + t * d[0];
            let z = o[2] + t * d[2];
            let fu = (x - w.u0) / w.pu;
            let fv = (z - w.v0) / w.pv;
            if fu >= 0.0 && fv >= 0.0 {
                let k = fu as u32;
                let m = fv as u32;
                let xu = x - w.u0 - k as f32 * w.pu;
                let zv = z - w.v0 - m as f32 * w.pv;
                if k < w.cols as u32
                    && m < w.rows as u32
                    && xu < w.wu
                    && zv < w.hv
                    && window_present(w.salt, k, m)
                {
                    // Inside the recess: the ray leaves the hole box through its back
                    // (glass) or one of its reveals (facade).
                    let x_lo = w.u0 + k as f32 * w.pu;
                    let z_lo = w.v0 + m as f32 * w.pv;
                    let back = -self.half[1] + w.depth;
                    let ty = (back - o[1]) / d[1];
                    let tx = if d[0] > 0.0 {
                        (x_lo + w.wu - o[0]) / d[0]
                    } else if d[0] < 0.0 {
                        (x_lo - o[0]) / d[0]
                    } else {
                        f32::INFINITY
                    };
                    let tz = if d[2] > 0.0 {
                        (z_lo + w.hv - o[2]) / d[2]
                    } else if d[2] < 0.0 {
                        (z_lo - o[2]) / d[2]
                    } else {
                        f32::INFINITY
                    };
                    return Some(if ty <= tx && ty <= tz {
                        Hit {
                            t: ty,
                            cos: d[1].abs(),
                            material: Material::Glass,
                        }
                    } else if tx <= tz {
                        Hit {
                            t: tx,
                            cos: d[0].abs(),
                            material: self.material,
                        }
                    } else {
                        Hit {
                            t: tz,
                            cos: d[2].abs(),
                            material: self.material,
                        }
                    });
                }
            }
        }
        Some(Hit {
            t,
            cos: d[axis].abs(),
            material: self.material,
        })
    }
}

/// Whether window (k, m) of a facade exists: about one in seven is missing, chosen by a
/// hash so the pattern is irregular but fixed.
#[inline]
fn window_present(salt: u32, k: u32, m: u32) -> bool {
    let mut h = salt ^ k.wrapping_mul(0x9E37_79B1) ^ m.wrapping_mul(0x85EB_CA77);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    !h.is_multiple_of(7)
}

/// Slab test against the box `[-h, h]`: entry distance and the axis of the entry face.
#[inline]
fn box_hit(o: [f32; 3], d: [f32; 3], h: [f32; 3]) -> Option<(f32, usize)> {
    let mut t_near = f32::NEG_INFINITY;
    let mut t_far = f32::INFINITY;
    let mut axis = 0;
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a].abs() > h[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let mut t0 = (-h[a] - o[a]) * inv;
        let mut t1 = (h[a] - o[a]) * inv;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
        }
        if t0 > t_near {
            t_near = t0;
            axis = a;
        }
        t_far = t_far.min(t1);
    }
    (t_near <= t_far && t_near > 0.0).then_some((t_near, axis))
}

#[inline]
fn cylinder_hit(o: [f32; 3], d: [f32; 3], r: f32, hz: f32, material: Material) -> Option<Hit> {
    let a = d[0] * d[0] + d[1] * d[1];
    let mut best: Option<Hit> = None;
    if a > 1e-12 {
        let b = o[0] * d[0] + o[1] * d[1];
        let c = o[0] * o[0] + o[1] * o[1] - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o[2] + t * d[2];
            if t > 0.0 && z.abs() <= hz {
                let nx = (o[0] + t * d[0]) / r;
                let ny = (o[1] + t * d[1]) / r;
                best = Some(Hit {
                    t,
                    cos: (nx * d[0] + ny * d[1]).abs(),
                    material,
                });
            }
        }
    }
    // Top cap, seen from above.
    if d[2] < 0.0 && o[2] > hz {
        let t = (hz - o[2]) / d[2];
        let x = o[0] + t * d[0];
        let y = o[1] + t * d[1];
        if x * x + y * y <= r * r && best.is_none_or(|b| t < b.t) {
            best = Some(Hit {
                t,
                cos: d[2].abs(),
                material,
            });
        }
    }
    best
}

#[inline]
fn ellipsoid_hit(o: [f32; 3], d: [f32; 3], r: [f32; 3], material: Material) -> Option<Hit> {
    let os = [o[0] / r[0], o[1] / r[1], o[2] / r[2]];
    let ds = [d[0] / r[0], d[1] / r[1], d[2] / r[2]];
    let a = ds[0] * ds[0] + ds[1] * ds[1] + ds[2] * ds[2];
    let b = os[0] * ds[0] + os[1] * ds[1] + os[2] * ds[2];
    let c = os[0] * os[0] + os[1] * os[1] + os[2] * os[2] - 1.0;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    if t <= 0.0 {
        return None;
    }
    let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
    let n = [
        p[0] / (r[0] * r[0]),
        p[1] / (r[1] * r[1]),
        p[2] / (r[2] * r[2]),
    ];
    let nn = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    Some(Hit {
        t,
        cos: ((n[0] * d[0] + n[1] * d[1] + n[2] * d[2]) / nn).abs(),
        material,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_front_face() {
        let p = Prim::cuboid([0.0; 3], 0.0, [1.0, 1.0, 1.0], Material::Facade);
        let h = p
            .intersect_local([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0])
            .unwrap();
        assert!((h.t - 4.0).abs() < 1e-6 && (h.cos - 1.0).abs() < 1e-6);
        assert!(
            p.intersect_local([-5.0, 3.0, 0.0], [1.0, 0.0, 0.0])
                .is_none()
        );
    }

    #[test]
    fn window_recess_is_deeper_than_wall() {
        let w = Windows {
            u0: -0.5,
            pu: 3.0,
            wu: 1.0,
            cols: 1,
            v0: -0.5,
            pv: 3.0,
            hv: 1.0,
            rows: 1,
            depth: 0.3,
            salt: 1,
        };
        let p = Prim {
            shape: Shape::Facade(w),
            center: [0.0; 3],
            yaw: 0.0,
            half: [5.0, 2.0, 5.0],
            material: Material::Facade,
        };
        assert!(window_present(1, 0, 0));
        let glass = p
            .intersect_local([0.0, -10.0, 0.0], [0.0, 1.0, 0.0])
            .unwrap();
        assert!((glass.t - 8.3).abs() < 1e-5 && glass.material == Material::Glass);
        let wall = p
            .intersect_local([2.0, -10.0, 0.0], [0.0, 1.0, 0.0])
            .unwrap();
        assert!((wall.t - 8.0).abs() < 1e-5 && wall.material == Material::Facade);
    }

    #[test]
    fn cylinder_and_ellipsoid() {
        let c = Prim {
            shape: Shape::Cylinder,
            center: [0.0; 3],
            yaw: 0.0,
            half: [0.5, 0.5, 2.0],
            material: Material::Metal,
        };
        let h = c
            .intersect_local([-3.0, 0.0, 1.0], [1.0, 0.0, 0.0])
            .unwrap();
        assert!((h.t - 2.5).abs() < 1e-6);
        let e = Prim {
            shape: Shape::Ellipsoid,
            half: [2.0, 1.0, 1.0],
            ..c
        };
        let h = e
            .intersect_local([-5.0, 0.0, 0.0], [1.0, 0.0, 0.0])
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-6);
    }
}
