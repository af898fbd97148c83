//! Street scenes generated along the driven path, and their spatial index.
//!
//! Objects are placed in bands beside the path (kerb, sidewalk, building line) with every
//! size, spacing and setback drawn at random, so no two stretches of street look alike:
//! the odometry matches FPFH features, and a periodic street would make that ambiguous
//! in a way real streets are not. Every object is checked against the road corridor (a
//! band around the whole path, up to a clearance height) and dropped if it would intrude.
//! Objects are binned by centre in a 2D grid; a sweep looks up the cells within range, so
//! its cost does not grow with the length of the route.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::ground::Ground;
use super::shapes::{Material, Prim, Shape, Windows};
use crate::config::Validator;
use crate::error::Result;

/// Scene presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ScenePreset {
    /// Dense street canyon: facades 6-20 m away, parked cars, poles, a few trees.
    Urban,
    /// Detached houses set back behind hedges, many trees, fewer cars.
    Suburban,
    /// Motorway: two carriageways of three lanes with lane markings, guard rails on dense
    /// posts, delineators, roadside signs, gantries, overpasses, verge bushes and tree
    /// lines (an open road, weakly constrained along it, like KITTI 01).
    Highway,
    /// Long smooth walls and a ceiling, almost no features (degenerate).
    Tunnel,
    /// Open road with guard rails and ground only: along-road translation unobservable
    /// (honest `degenerate`).
    Sparse,
}

/// A range `[min, max]` to draw from uniformly.
pub type Span = [f64; 2];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Buildings on lots along the building line.
pub struct Buildings {
    /// Probability that a lot holds a building (else an open gap of lot length).
    pub density: f64,
    /// Distance from the path to the facade (m); near values are more likely.
    pub setback: Span,
    /// Building length along the road (m).
    pub length: Span,
    /// Building depth away from the road (m).
    pub depth: Span,
    /// Building height (m).
    pub height: Span,
    /// Gap between neighbouring buildings (m).
    pub gap: Span,
    /// Probability that a building is split into parts at different setbacks.
    pub recess_prob: f64,
    /// Setback difference of such parts (m).
    pub recess_depth: Span,
    /// Probability that a facade has windows.
    pub window_prob: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Cars parked along the kerb.
pub struct Cars {
    /// Probability that a parking slot is taken.
    pub density: f64,
    /// Gap between parked cars (m).
    pub gap: Span,
    /// Probability that a parked vehicle is a van or truck.
    pub van_prob: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Poles beyond the kerb, some carrying a sign or a lamp arm.
pub struct Poles {
    /// Distance between poles along the road (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Pole height (m).
    pub height: Span,
    /// Probability that a pole carries a sign.
    pub sign_prob: f64,
    /// Probability that a pole taller than the corridor carries a lamp arm.
    pub lamp_prob: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Trees beyond the kerb: a trunk under a crown of overlapping ellipsoids.
pub struct Trees {
    /// Distance between tree slots (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Probability that a slot holds a tree.
    pub density: f64,
    /// Distance beyond the kerb (m).
    pub offset: Span,
    /// Crown size (m, radius of the whole crown).
    pub crown: Span,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Hedges and garden walls along the path.
pub struct Hedges {
    /// Probability that a stretch of hedge / garden wall is present.
    pub density: f64,
    /// Distance from the path (m).
    pub offset: Span,
    /// Hedge or wall height (m).
    pub height: Span,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// Guard rails on posts, each side of the path.
pub struct Rails {
    /// Whether the scene has guard rails.
    pub enabled: bool,
    /// Distance from the path (m), each side.
    pub offset: f64,
    /// Mean post spacing (m).
    pub post_spacing: f64,
    /// Relative jitter of each post gap: drawn from `post_spacing * [1 - j, 1 + j]`.
    #[serde(default = "default_post_jitter")]
    pub post_jitter: f64,
}

fn default_post_jitter() -> f64 {
    0.15
}

/// Road markings: thin paint strips lying on the ground, following the path. They are
/// laid on the road itself, so they bypass the corridor check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Markings {
    /// Lateral offsets (m, positive = left) of solid lines (carriageway edges).
    pub solid: Vec<f64>,
    /// Lateral offsets (m) of dashed lines (between lanes).
    pub dashed: Vec<f64>,
    /// Line width (m), drawn once per line.
    pub width: Span,
    /// Length of a dash and of the gap after it (m).
    pub dash: f64,
    /// Length of the gap after a dash (m).
    pub gap: f64,
}

impl Default for Markings {
    fn default() -> Markings {
        Markings {
            solid: Vec::new(),
            dashed: Vec::new(),
            width: [0.15, 0.3],
            dash: 6.0,
            gap: 12.0,
        }
    }
}

/// Delineator posts: short posts with a reflector on top, at the verge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Delineators {
    /// Distance between posts along the road (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Distance beyond the kerb (m).
    pub offset: Span,
    /// Post height (m).
    pub height: Span,
}

impl Default for Delineators {
    fn default() -> Delineators {
        Delineators {
            spacing: [0.0, 0.0],
            offset: [0.3, 0.8],
            height: [0.9, 1.1],
        }
    }
}

/// Roadside signs: a board on two legs, facing the traffic.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Signs {
    /// Distance between signs along the road (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Distance from the kerb to the board's near edge (m).
    pub offset: Span,
    /// Board width (across the road) and height (m).
    pub width: Span,
    /// Board height (m).
    pub height: Span,
    /// Height of the board's bottom edge above the ground (m).
    pub clearance: Span,
}

impl Default for Signs {
    fn default() -> Signs {
        Signs {
            spacing: [0.0, 0.0],
            offset: [1.0, 4.0],
            width: [2.0, 4.0],
            height: [1.5, 3.0],
            clearance: [1.8, 2.4],
        }
    }
}

/// Sign gantries: a beam across the carriageway on two pillars, carrying sign panels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Gantries {
    /// Distance between gantries along the road (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Distance from the path to the pillars, left and right (m).
    pub pillars: [f64; 2],
    /// Height of the beam's underside above the road (m).
    pub height: Span,
    /// Most sign panels on one gantry (at least one).
    pub max_panels: u32,
}

impl Default for Gantries {
    fn default() -> Gantries {
        Gantries {
            spacing: [0.0, 0.0],
            pillars: [9.0, 10.0],
            height: [6.0, 7.0],
            max_panels: 3,
        }
    }
}

/// Overpasses: a bridge deck across the road on rows of piers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Overpasses {
    /// Distance between overpasses along the road (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Deck width along the road (m).
    pub width: Span,
    /// Deck length across the road (m), centred between the outer piers.
    pub span: Span,
    /// Height of the deck's underside above the road (m).
    pub clearance: Span,
    /// Distance from the path to the outer pier rows, left and right (m).
    pub piers: [f64; 2],
    /// Lateral offsets of further pier rows (a median), m (positive = left).
    pub inner_piers: Vec<f64>,
}

impl Default for Overpasses {
    fn default() -> Overpasses {
        Overpasses {
            spacing: [0.0, 0.0],
            width: [10.0, 15.0],
            span: [50.0, 70.0],
            clearance: [5.5, 7.0],
            piers: [26.0, 11.0],
            inner_piers: Vec::new(),
        }
    }
}

/// Bushes: clusters of low foliage at the verge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bushes {
    /// Distance between bush slots (m); `[0, 0]` disables them.
    pub spacing: Span,
    /// Probability that a slot holds a bush.
    pub density: f64,
    /// Distance beyond the kerb (m).
    pub offset: Span,
    /// Bush radius (m).
    pub size: Span,
}

impl Default for Bushes {
    fn default() -> Bushes {
        Bushes {
            spacing: [0.0, 0.0],
            density: 0.0,
            offset: [0.5, 6.0],
            size: [0.6, 1.8],
        }
    }
}

/// A lane of moving traffic (`--dynamic`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lane {
    /// Lateral offset from the path (m, positive = left).
    pub offset: f64,
    /// Whether its traffic drives against the sensor's direction.
    pub oncoming: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
/// A tunnel around the whole path: two walls and a ceiling.
pub struct Tunnel {
    /// Whether the path runs in a tunnel.
    pub enabled: bool,
    /// Distance from the path to each wall (m).
    pub half_width: f64,
    /// Ceiling height above the road (m).
    pub height: f64,
}

/// Everything a preset decides. A simulator TOML's `[scene]` table overrides any of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneParams {
    /// The preset these values come from.
    pub preset: ScenePreset,
    /// No object comes closer to the path than this (m), up to `corridor_height`.
    pub corridor_half_width: f64,
    /// Clearance above the road (m): objects above it (ceilings, crowns, lamp arms) may
    /// overhang the corridor.
    pub corridor_height: f64,
    /// Distance from the path to the kerb, left and right (m): parked cars stand inside
    /// it, poles and trees beyond it. Traffic drives on the left-hand lane (right-hand
    /// traffic, the KITTI case), so the left kerb is farther.
    pub kerb: [f64; 2],
    /// Lateral offset of the moving-traffic lane (`--dynamic`), m (positive = left).
    pub traffic_lane: f64,
    /// Lanes of moving traffic; when given, each moving car drives in one of them (and
    /// `traffic_lane` is unused).
    #[serde(default)]
    pub traffic_lanes: Vec<Lane>,
    /// Buildings along the building line.
    pub buildings: Buildings,
    /// Parked cars.
    pub cars: Cars,
    /// Poles.
    pub poles: Poles,
    /// Trees.
    pub trees: Trees,
    /// Hedges and garden walls.
    pub hedges: Hedges,
    /// Guard rails.
    pub rails: Rails,
    /// The tunnel.
    pub tunnel: Tunnel,
    #[serde(default)]
    /// Road markings.
    pub markings: Markings,
    #[serde(default)]
    /// Delineator posts.
    pub delineators: Delineators,
    #[serde(default)]
    /// Roadside signs.
    pub signs: Signs,
    #[serde(default)]
    /// Sign gantries across the road.
    pub gantries: Gantries,
    #[serde(default)]
    /// Bridges over the road.
    pub overpasses: Overpasses,
    #[serde(default)]
    /// Verge bushes.
    pub bushes: Bushes,
}

impl ScenePreset {
    /// The scene values of this preset.
    pub fn params(self) -> SceneParams {
        let urban = SceneParams {
            preset: self,
            corridor_half_width: 2.5,
            corridor_height: 4.0,
            kerb: [8.0, 5.2],
            traffic_lane: 3.5,
            traffic_lanes: Vec::new(),
            buildings: Buildings {
                density: 0.9,
                setback: [6.0, 20.0],
                length: [8.0, 32.0],
                depth: [8.0, 20.0],
                height: [7.0, 24.0],
                gap: [0.5, 7.0],
                recess_prob: 0.45,
                recess_depth: [0.5, 3.0],
                window_prob: 0.85,
            },
            cars: Cars {
                density: 0.7,
                gap: [0.7, 3.5],
                van_prob: 0.12,
            },
            poles: Poles {
                spacing: [14.0, 40.0],
                height: [3.5, 9.0],
                sign_prob: 0.35,
                lamp_prob: 0.4,
            },
            trees: Trees {
                spacing: [8.0, 30.0],
                density: 0.35,
                offset: [0.8, 1.5],
                crown: [1.5, 3.0],
            },
            hedges: Hedges {
                density: 0.0,
                offset: [9.0, 12.0],
                height: [0.8, 1.5],
            },
            rails: Rails {
                enabled: false,
                offset: 4.5,
                post_spacing: 2.0,
                post_jitter: default_post_jitter(),
            },
            tunnel: Tunnel {
                enabled: false,
                half_width: 5.5,
                height: 5.2,
            },
            markings: Markings::default(),
            delineators: Delineators::default(),
            signs: Signs::default(),
            gantries: Gantries::default(),
            overpasses: Overpasses::default(),
            bushes: Bushes::default(),
        };
        // The motorway's cross-section (lateral offsets, positive = left): the sensor
        // drives in the middle of three lanes; a median rail separates the oncoming
        // carriageway, whose outer verge is the left kerb.
        const LANE: f64 = 3.75;
        let oncoming_edge = 10.0;
        let highway = SceneParams {
            kerb: [24.0, 9.0],
            traffic_lane: LANE,
            traffic_lanes: [-LANE, LANE]
                .into_iter()
                .map(|offset| Lane {
                    offset,
                    oncoming: false,
                })
                .chain((0..3).map(|i| Lane {
                    offset: oncoming_edge + (i as f64 + 0.5) * LANE,
                    oncoming: true,
                }))
                .collect(),
            buildings: Buildings {
                density: 0.08,
                setback: [35.0, 70.0],
                length: [15.0, 50.0],
                depth: [10.0, 30.0],
                height: [5.0, 15.0],
                gap: [30.0, 150.0],
                recess_prob: 0.2,
                recess_depth: [1.0, 5.0],
                window_prob: 0.3,
            },
            cars: Cars {
                density: 0.0,
                gap: [10.0, 50.0],
                van_prob: 0.3,
            },
            poles: Poles {
                spacing: [50.0, 140.0],
                height: [6.0, 10.0],
                sign_prob: 0.4,
                lamp_prob: 0.3,
            },
            trees: Trees {
                spacing: [4.0, 14.0],
                density: 0.6,
                offset: [8.0, 25.0],
                crown: [2.0, 4.5],
            },
            hedges: Hedges {
                density: 0.0,
                offset: [12.0, 20.0],
                height: [1.0, 2.0],
            },
            rails: Rails {
                enabled: true,
                offset: 8.0,
                post_spacing: 3.0,
                post_jitter: 0.33,
            },
            markings: Markings {
                solid: vec![
                    -1.5 * LANE - 0.025,
                    1.5 * LANE + 0.025,
                    oncoming_edge,
                    oncoming_edge + 3.0 * LANE + 0.05,
                ],
                dashed: vec![
                    -0.5 * LANE,
                    0.5 * LANE,
                    oncoming_edge + LANE,
                    oncoming_edge + 2.0 * LANE,
                ],
                ..Markings::default()
            },
            delineators: Delineators {
                spacing: [45.0, 55.0],
                ..Delineators::default()
            },
            signs: Signs {
                spacing: [200.0, 600.0],
                ..Signs::default()
            },
            gantries: Gantries {
                spacing: [500.0, 1500.0],
                pillars: [9.0, 10.0],
                ..Gantries::default()
            },
            overpasses: Overpasses {
                spacing: [1000.0, 3000.0],
                inner_piers: vec![9.0],
                ..Overpasses::default()
            },
            bushes: Bushes {
                spacing: [3.0, 12.0],
                density: 0.6,
                ..Bushes::default()
            },
            ..urban.clone()
        };
        match self {
            ScenePreset::Urban => urban,
            ScenePreset::Suburban => SceneParams {
                buildings: Buildings {
                    density: 0.6,
                    setback: [11.0, 20.0],
                    length: [8.0, 16.0],
                    depth: [8.0, 12.0],
                    height: [4.0, 9.0],
                    gap: [4.0, 16.0],
                    recess_prob: 0.5,
                    recess_depth: [1.0, 4.0],
                    window_prob: 0.8,
                },
                cars: Cars {
                    density: 0.3,
                    gap: [2.0, 10.0],
                    van_prob: 0.1,
                },
                poles: Poles {
                    spacing: [25.0, 50.0],
                    height: [4.0, 8.0],
                    sign_prob: 0.2,
                    lamp_prob: 0.5,
                },
                trees: Trees {
                    spacing: [5.0, 14.0],
                    density: 0.75,
                    offset: [0.8, 5.0],
                    crown: [1.5, 4.0],
                },
                hedges: Hedges {
                    density: 0.55,
                    offset: [9.5, 11.0],
                    height: [0.8, 1.8],
                },
                ..urban
            },
            ScenePreset::Highway => highway,
            ScenePreset::Sparse => SceneParams {
                buildings: Buildings {
                    density: 0.0,
                    ..highway.buildings.clone()
                },
                poles: Poles {
                    spacing: [0.0, 0.0],
                    ..highway.poles.clone()
                },
                trees: Trees {
                    spacing: [0.0, 0.0],
                    ..highway.trees.clone()
                },
                markings: Markings::default(),
                delineators: Delineators::default(),
                signs: Signs::default(),
                gantries: Gantries::default(),
                overpasses: Overpasses::default(),
                bushes: Bushes::default(),
                ..highway
            },
            ScenePreset::Tunnel => SceneParams {
                kerb: [5.0, 5.0],
                buildings: Buildings {
                    density: 0.0,
                    ..urban.buildings.clone()
                },
                cars: Cars {
                    density: 0.0,
                    ..urban.cars.clone()
                },
                poles: Poles {
                    spacing: [0.0, 0.0],
                    ..urban.poles.clone()
                },
                trees: Trees {
                    spacing: [0.0, 0.0],
                    ..urban.trees.clone()
                },
                tunnel: Tunnel {
                    enabled: true,
                    half_width: 5.5,
                    height: 5.2,
                },
                ..urban
            },
        }
    }
}

/// What a scene variant changed, family by family (`SceneParams::variant`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct VariantDraw {
    /// Families switched off.
    pub off: Vec<&'static str>,
    /// Density / spacing factors of the families kept (1 = as in the preset).
    pub scaled: Vec<(&'static str, f64)>,
}

impl SceneParams {
    /// A variant of this scene drawn from `seed`: each object family of the preset is kept
    /// or switched off and its density scaled, so that one preset becomes a family of
    /// scenes an odometry was not tuned on (for the motorway: rails with dense or sparse
    /// posts, no lane paint, no delineators, no gantries or overpasses, bare or wooded
    /// verges). The tunnel and the sparse road have no optional families and stay as they
    /// are; the road layout, the corridor and the traffic lanes never change.
    pub fn variant(&self, seed: u64) -> (SceneParams, VariantDraw) {
        let mut p = self.clone();
        let mut draw = VariantDraw::default();
        if matches!(self.preset, ScenePreset::Tunnel | ScenePreset::Sparse) {
            return (p, draw);
        }
        let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x5CE7_E5EE_D000_0001);
        // Off with probability `off`, else scaled by a factor in [lo, hi]: the factor
        // multiplies a density, or divides a spacing.
        fn pick(
            rng: &mut Pcg64Mcg,
            draw: &mut VariantDraw,
            name: &'static str,
            [off, lo, hi]: [f64; 3],
        ) -> Option<f64> {
            let u: f64 = rng.random();
            let f = lo + (hi - lo) * rng.random::<f64>();
            if u < off {
                draw.off.push(name);
                None
            } else {
                draw.scaled.push((name, f));
                Some(f)
            }
        }
        let spaced = |s: Span, f: Option<f64>| match f {
            Some(f) if s[1] > 0.0 => [s[0] / f, s[1] / f],
            _ => [0.0, 0.0],
        };
        let dense = |d: f64, f: Option<f64>| f.map_or(0.0, |f| (d * f).min(1.0));
        if self.buildings.density > 0.0 {
            let f = pick(&mut rng, &mut draw, "buildings", [0.2, 0.3, 1.3]);
            p.buildings.density = dense(self.buildings.density, f);
        }
        if self.cars.density > 0.0 {
            let f = pick(&mut rng, &mut draw, "cars", [0.2, 0.3, 1.5]);
            p.cars.density = dense(self.cars.density, f);
        }
        if self.poles.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "poles", [0.2, 0.5, 2.0]);
            p.poles.spacing = spaced(self.poles.spacing, f);
        }
        if self.trees.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "trees", [0.25, 0.3, 1.5]);
            p.trees.spacing = spaced(self.trees.spacing, f);
        }
        if self.hedges.density > 0.0 {
            let f = pick(&mut rng, &mut draw, "hedges", [0.3, 0.5, 1.5]);
            p.hedges.density = dense(self.hedges.density, f);
        }
        if self.rails.enabled {
            // Rails stay (a motorway has them); their posts range from dense to a rail
            // almost without posts.
            let f = 0.1 + 1.4 * rng.random::<f64>();
            p.rails.post_spacing = (self.rails.post_spacing / f).clamp(0.5, 50.0);
            draw.scaled.push(("rail posts", f));
        }
        if !self.markings.solid.is_empty() || !self.markings.dashed.is_empty() {
            if rng.random::<f64>() < 0.35 {
                p.markings = Markings::default();
                draw.off.push("lane paint");
            } else if rng.random::<f64>() < 0.4 {
                p.markings.dashed.clear();
                draw.off.push("dashed lines");
            }
        }
        if self.delineators.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "delineators", [0.4, 0.5, 2.0]);
            p.delineators.spacing = spaced(self.delineators.spacing, f);
        }
        if self.signs.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "signs", [0.3, 0.3, 2.0]);
            p.signs.spacing = spaced(self.signs.spacing, f);
        }
        if self.gantries.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "gantries", [0.5, 0.5, 2.0]);
            p.gantries.spacing = spaced(self.gantries.spacing, f);
        }
        if self.overpasses.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "overpasses", [0.5, 0.5, 2.0]);
            p.overpasses.spacing = spaced(self.overpasses.spacing, f);
        }
        if self.bushes.spacing[1] > 0.0 {
            let f = pick(&mut rng, &mut draw, "bushes", [0.3, 0.3, 1.5]);
            p.bushes.spacing = spaced(self.bushes.spacing, f);
        }
        (p, draw)
    }
}

impl SceneParams {
    /// Checks every `scene.*` key; errors name the dotted key.
    pub fn validate(&self, v: &mut Validator) -> Result<()> {
        v.range(
            "scene.corridor_half_width",
            self.corridor_half_width,
            0.5,
            20.0,
        )?;
        v.range("scene.corridor_height", self.corridor_height, 1.0, 20.0)?;
        for (i, k) in self.kerb.iter().enumerate() {
            v.range(
                &format!("scene.kerb[{i}]"),
                *k,
                self.corridor_half_width,
                50.0,
            )?;
        }
        let spans: [(&str, Span, f64, f64); 15] = [
            (
                "scene.buildings.setback",
                self.buildings.setback,
                0.0,
                500.0,
            ),
            ("scene.buildings.length", self.buildings.length, 1.0, 200.0),
            ("scene.buildings.depth", self.buildings.depth, 0.5, 100.0),
            ("scene.buildings.height", self.buildings.height, 0.5, 200.0),
            ("scene.buildings.gap", self.buildings.gap, 0.0, 500.0),
            (
                "scene.buildings.recess_depth",
                self.buildings.recess_depth,
                0.0,
                20.0,
            ),
            ("scene.cars.gap", self.cars.gap, 0.0, 500.0),
            ("scene.poles.spacing", self.poles.spacing, 0.0, 1000.0),
            ("scene.poles.height", self.poles.height, 0.5, 30.0),
            ("scene.trees.spacing", self.trees.spacing, 0.0, 1000.0),
            ("scene.trees.offset", self.trees.offset, 0.0, 200.0),
            ("scene.trees.crown", self.trees.crown, 0.3, 15.0),
            ("scene.hedges.offset", self.hedges.offset, 0.0, 200.0),
            ("scene.hedges.height", self.hedges.height, 0.1, 10.0),
            (
                "scene.tunnel.half_width",
                [self.tunnel.half_width, self.tunnel.half_width],
                self.corridor_half_width,
                50.0,
            ),
        ];
        for (key, s, lo, hi) in spans {
            v.range(&format!("{key}[0]"), s[0], lo, hi)?;
            v.range(&format!("{key}[1]"), s[1], lo, hi)?;
            v.check(key, s[0] <= s[1], "min must not exceed max")?;
        }
        let probs = [
            ("scene.buildings.density", self.buildings.density),
            ("scene.buildings.recess_prob", self.buildings.recess_prob),
            ("scene.buildings.window_prob", self.buildings.window_prob),
            ("scene.cars.density", self.cars.density),
            ("scene.cars.van_prob", self.cars.van_prob),
            ("scene.poles.sign_prob", self.poles.sign_prob),
            ("scene.poles.lamp_prob", self.poles.lamp_prob),
            ("scene.trees.density", self.trees.density),
            ("scene.hedges.density", self.hedges.density),
        ];
        for (key, p) in probs {
            v.range(key, p, 0.0, 1.0)?;
        }
        v.range(
            "scene.rails.offset",
            self.rails.offset,
            self.corridor_half_width,
            50.0,
        )?;
        v.range(
            "scene.rails.post_spacing",
            self.rails.post_spacing,
            0.5,
            50.0,
        )?;
        v.range(
            "scene.tunnel.height",
            self.tunnel.height,
            self.corridor_height,
            50.0,
        )?;
        v.range("scene.rails.post_jitter", self.rails.post_jitter, 0.0, 0.9)?;
        self.validate_highway(v)
    }

    /// The ranges of the motorway families.
    fn validate_highway(&self, v: &mut Validator) -> Result<()> {
        let spans: [(&str, Span, f64, f64); 19] = [
            ("scene.markings.width", self.markings.width, 0.05, 1.0),
            (
                "scene.delineators.spacing",
                self.delineators.spacing,
                0.0,
                1000.0,
            ),
            (
                "scene.delineators.offset",
                self.delineators.offset,
                0.0,
                50.0,
            ),
            (
                "scene.delineators.height",
                self.delineators.height,
                0.3,
                3.0,
            ),
            ("scene.signs.spacing", self.signs.spacing, 0.0, 10_000.0),
            ("scene.signs.offset", self.signs.offset, 0.0, 100.0),
            ("scene.signs.width", self.signs.width, 0.3, 20.0),
            ("scene.signs.height", self.signs.height, 0.3, 10.0),
            ("scene.signs.clearance", self.signs.clearance, 0.0, 10.0),
            (
                "scene.gantries.spacing",
                self.gantries.spacing,
                0.0,
                10_000.0,
            ),
            (
                "scene.gantries.height",
                self.gantries.height,
                self.corridor_height + 1.0,
                30.0,
            ),
            (
                "scene.overpasses.spacing",
                self.overpasses.spacing,
                0.0,
                20_000.0,
            ),
            ("scene.overpasses.width", self.overpasses.width, 2.0, 100.0),
            ("scene.overpasses.span", self.overpasses.span, 5.0, 300.0),
            (
                "scene.overpasses.clearance",
                self.overpasses.clearance,
                self.corridor_height,
                30.0,
            ),
            ("scene.bushes.spacing", self.bushes.spacing, 0.0, 1000.0),
            ("scene.bushes.offset", self.bushes.offset, 0.0, 200.0),
            ("scene.bushes.size", self.bushes.size, 0.2, 5.0),
            (
                "scene.gantries.pillars",
                self.gantries.pillars,
                self.corridor_half_width + 0.5,
                100.0,
            ),
        ];
        for (key, s, lo, hi) in spans {
            v.range(&format!("{key}[0]"), s[0], lo, hi)?;
            v.range(&format!("{key}[1]"), s[1], lo, hi)?;
        }
        // Pillars and piers are pairs (left, right), not spans: no ordering.
        for (key, s, _, _) in &spans[..18] {
            v.check(key, s[0] <= s[1], "min must not exceed max")?;
        }
        for (i, p) in self.overpasses.piers.iter().enumerate() {
            v.range(
                &format!("scene.overpasses.piers[{i}]"),
                *p,
                self.corridor_half_width + 1.0,
                150.0,
            )?;
        }
        for (i, p) in self.overpasses.inner_piers.iter().enumerate() {
            v.check(
                &format!("scene.overpasses.inner_piers[{i}]"),
                p.abs() >= self.corridor_half_width + 1.0 && p.abs() <= 150.0,
                "must lie clear of the corridor and within 150 m",
            )?;
        }
        let lines = self.markings.solid.iter().chain(&self.markings.dashed);
        for (i, o) in lines.enumerate() {
            v.range(&format!("scene.markings offset #{i}"), *o, -100.0, 100.0)?;
        }
        v.range("scene.markings.dash", self.markings.dash, 0.5, 100.0)?;
        v.range("scene.markings.gap", self.markings.gap, 0.0, 200.0)?;
        v.range("scene.bushes.density", self.bushes.density, 0.0, 1.0)?;
        v.range(
            "scene.gantries.max_panels",
            self.gantries.max_panels as f64,
            1.0,
            8.0,
        )?;
        v.range("scene.traffic_lane", self.traffic_lane, -100.0, 100.0)?;
        for (i, l) in self.traffic_lanes.iter().enumerate() {
            v.range(
                &format!("scene.traffic_lanes[{i}].offset"),
                l.offset,
                -100.0,
                100.0,
            )?;
        }
        Ok(())
    }
}

/// The path resampled by arc length (1 m), with smoothed headings and road heights.
pub struct PathFrame {
    /// (x, y, road z) per metre of arc.
    pts: Vec<[f64; 3]>,
    /// Unit heading per sample.
    dir: Vec<[f64; 2]>,
}

impl PathFrame {
    /// Resamples `path` (sensor positions) at every metre of arc, with road heights `mount_height`
    /// (m) below the sensor; a path shorter than that becomes a short straight street.
    pub fn new(path: &[[f64; 3]], mount_height: f64) -> PathFrame {
        let mut pts: Vec<[f64; 3]> = Vec::new();
        if let Some(p) = path.first() {
            pts.push([p[0], p[1], p[2] - mount_height]);
        }
        let mut carry = 0.0;
        for w in path.windows(2) {
            let (a, b) = (w[0], w[1]);
            let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let mut s = 1.0 - carry;
            while s <= len {
                let f = s / len;
                pts.push([
                    a[0] + f * (b[0] - a[0]),
                    a[1] + f * (b[1] - a[1]),
                    a[2] + f * (b[2] - a[2]) - mount_height,
                ]);
                s += 1.0;
            }
            carry = len - (s - 1.0);
        }
        if pts.len() < 2 {
            // A standing car: give it a short street along +x.
            let p = pts.first().copied().unwrap_or([0.0; 3]);
            pts = (-60..=60).map(|i| [p[0] + i as f64, p[1], p[2]]).collect();
        }
        let n = pts.len();
        let dir = (0..n)
            .map(|i| {
                let a = pts[i.saturating_sub(4)];
                let b = pts[(i + 4).min(n - 1)];
                let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
                let l = dx.hypot(dy).max(1e-9);
                [dx / l, dy / l]
            })
            .collect();
        PathFrame { pts, dir }
    }

    /// Arc length covered (m).
    pub fn len(&self) -> f64 {
        (self.pts.len() - 1) as f64
    }

    /// Whether the path has fewer than two samples.
    pub fn is_empty(&self) -> bool {
        self.pts.len() < 2
    }

    /// The samples: (x, y, road z) per metre of arc (m).
    pub fn points(&self) -> &[[f64; 3]] {
        &self.pts
    }

    /// Position `off` metres left of the path at arc length `s`, and the heading there.
    pub fn at(&self, s: f64, off: f64) -> ([f64; 2], f64) {
        let s = s.clamp(0.0, self.len());
        let i = (s as usize).min(self.pts.len() - 2);
        let f = s - i as f64;
        let (a, b) = (self.pts[i], self.pts[i + 1]);
        let d = self.dir[if f < 0.5 { i } else { i + 1 }];
        let x = a[0] + f * (b[0] - a[0]) - d[1] * off;
        let y = a[1] + f * (b[1] - a[1]) + d[0] * off;
        ([x, y], d[1].atan2(d[0]))
    }
}

/// Finds path samples near a point (2D grid over samples every 0.5 m).
struct Corridor {
    samples: Vec<[f64; 3]>,
    index: Grid,
}

impl Corridor {
    fn new(path: &PathFrame) -> Corridor {
        let mut samples = Vec::new();
        for w in path.points().windows(2) {
            samples.push(w[0]);
            samples.push([
                0.5 * (w[0][0] + w[1][0]),
                0.5 * (w[0][1] + w[1][1]),
                0.5 * (w[0][2] + w[1][2]),
            ]);
        }
        samples.extend(path.points().last().copied());
        let centers: Vec<[f64; 2]> = samples.iter().map(|p| [p[0], p[1]]).collect();
        Corridor {
            index: Grid::new(&centers, 8.0),
            samples,
        }
    }

    /// Whether `p` keeps clear of the corridor: farther than `half_width` from every path
    /// sample, or entirely above `height` over that sample's road.
    fn clear(&self, p: &Prim, half_width: f64, height: f64) -> bool {
        // Samples are 0.5 m apart: a point 2.5 m from the path line is at most
        // 2.5 m + 0.0125 m from its nearest sample, hence the small margin.
        let hw = half_width + 0.02;
        let (z0, _) = p.z_range();
        let mut ok = true;
        self.index
            .for_each_near([p.center[0], p.center[1]], p.footprint_radius() + hw, |i| {
                let s = self.samples[i as usize];
                if ok && z0 < s[2] + height && p.footprint_distance([s[0], s[1]]) < hw {
                    ok = false;
                }
            });
        ok
    }
}

/// A uniform 2D grid over item centres, in compressed rows (cell -> item ids).
pub struct Grid {
    x0: f64,
    y0: f64,
    cell: f64,
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    /// Bins the item `centers` (m) in square cells of edge `cell` (m).
    pub fn new(centers: &[[f64; 2]], cell: f64) -> Grid {
        let (mut xmin, mut ymin, mut xmax, mut ymax) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        if let Some(c) = centers.first() {
            (xmin, ymin, xmax, ymax) = (c[0], c[1], c[0], c[1]);
        }
        for c in centers {
            xmin = xmin.min(c[0]);
            ymin = ymin.min(c[1]);
            xmax = xmax.max(c[0]);
            ymax = ymax.max(c[1]);
        }
        let nx = ((xmax - xmin) / cell) as usize + 1;
        let ny = ((ymax - ymin) / cell) as usize + 1;
        let cell_of = |c: &[f64; 2]| {
            let i = (((c[0] - xmin) / cell) as usize).min(nx - 1);
            let j = (((c[1] - ymin) / cell) as usize).min(ny - 1);
            j * nx + i
        };
        let mut start = vec![0u32; nx * ny + 1];
        for c in centers {
            start[cell_of(c) + 1] += 1;
        }
        for k in 0..nx * ny {
            start[k + 1] += start[k];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; centers.len()];
        for (id, c) in centers.iter().enumerate() {
            let k = cell_of(c);
            items[fill[k] as usize] = id as u32;
            fill[k] += 1;
        }
        Grid {
            x0: xmin,
            y0: ymin,
            cell,
            nx,
            ny,
            start,
            items,
        }
    }

    /// Calls `f` with every item whose centre may lie within `r` of `p` (cell granular),
    /// in a fixed order.
    pub fn for_each_near(&self, p: [f64; 2], r: f64, mut f: impl FnMut(u32)) {
        let lo_i = ((p[0] - r - self.x0) / self.cell).floor().max(0.0) as usize;
        let lo_j = ((p[1] - r - self.y0) / self.cell).floor().max(0.0) as usize;
        let hi_i = ((p[0] + r - self.x0) / self.cell).floor();
        let hi_j = ((p[1] + r - self.y0) / self.cell).floor();
        if hi_i < 0.0 || hi_j < 0.0 {
            return;
        }
        let hi_i = (hi_i as usize).min(self.nx - 1);
        let hi_j = (hi_j as usize).min(self.ny - 1);
        for j in lo_j..=hi_j {
            for i in lo_i..=hi_i {
                let k = j * self.nx + i;
                for &id in &self.items[self.start[k] as usize..self.start[k + 1] as usize] {
                    f(id);
                }
            }
        }
    }
}

/// A car driving along a traffic lane (an outlier for the odometry).
#[derive(Clone, Copy, Debug)]
pub struct MovingCar {
    /// Arc length at t = 0 (m).
    pub s0: f64,
    /// Lateral offset of its lane (m, positive = left).
    pub lane: f64,
    /// Signed speed along the path (m/s).
    pub speed: f64,
    /// Car length (m).
    pub length: f64,
    /// Car width (m).
    pub width: f64,
    /// Car height (m).
    pub height: f64,
}

/// How many objects of each family a scene holds (objects, not primitives).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FamilyCounts {
    /// Poles.
    pub poles: usize,
    /// Guard-rail posts.
    pub rail_posts: usize,
    /// Delineator posts.
    pub delineators: usize,
    /// Roadside boards, signs on poles and gantry panels.
    pub signs: usize,
    /// Sign gantries.
    pub gantries: usize,
    /// Overpasses.
    pub overpasses: usize,
    /// Trees.
    pub trees: usize,
    /// Bushes.
    pub bushes: usize,
    /// Length of paint laid (m, summed over the lines).
    pub paint_m: usize,
}

/// Features per 100 m of road, for comparing scenes with the roads they stand for.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SceneDensity {
    /// Length of road the scene covers (m).
    pub road_m: f64,
    /// Poles, guard-rail posts and delineators (vertical line features).
    pub vertical_per_100m: f64,
    /// Poles per 100 m.
    pub poles_per_100m: f64,
    /// Guard-rail posts per 100 m.
    pub rail_posts_per_100m: f64,
    /// Delineator posts per 100 m.
    pub delineators_per_100m: f64,
    /// Signs per 100 m.
    pub signs_per_100m: f64,
    /// Gantries per 100 m.
    pub gantries_per_100m: f64,
    /// Overpasses per 100 m.
    pub overpasses_per_100m: f64,
    /// Trees and bushes.
    pub vegetation_per_100m: f64,
    /// Trees per 100 m.
    pub trees_per_100m: f64,
    /// Bushes per 100 m.
    pub bushes_per_100m: f64,
    /// Metres of lane marking per 100 m of road.
    pub paint_m_per_100m: f64,
    /// All static primitives per 100 m.
    pub primitives_per_100m: f64,
}

/// The static scene, its index, the ground and the moving cars.
pub struct Scene {
    /// The values the scene is generated from.
    pub params: SceneParams,
    /// The static primitives.
    pub prims: Vec<Prim>,
    /// The ground's height field.
    pub ground: Ground,
    /// The driven path, resampled by arc length.
    pub path: PathFrame,
    /// The moving cars (`--dynamic`).
    pub cars: Vec<MovingCar>,
    /// Objects per family.
    pub counts: FamilyCounts,
    index: Grid,
    max_radius: f64,
}

impl Scene {
    /// Generates the scene along `path` (sensor positions) with sensor `mount_height`.
    pub fn generate(
        params: &SceneParams,
        path: &[[f64; 3]],
        mount_height: f64,
        seed: u64,
        dynamic: usize,
    ) -> Scene {
        let frame = PathFrame::new(path, mount_height);
        let ground = Ground::new(frame.points(), 4.0, 160.0, 10.0);
        let corridor = Corridor::new(&frame);
        let mut g = Gen {
            p: params,
            path: &frame,
            ground: &ground,
            corridor: &corridor,
            prims: Vec::new(),
            counts: FamilyCounts::default(),
        };
        // One RNG stream per object family and side, so that changing the density of
        // one family does not reshuffle all the others.
        let rng = |k: u64| Pcg64Mcg::seed_from_u64(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        for (side_i, side) in [1.0f64, -1.0].into_iter().enumerate() {
            let k = side_i as u64 * 16;
            g.buildings(&mut rng(k + 1), side);
            g.cars(&mut rng(k + 2), side);
            g.poles(&mut rng(k + 3), side);
            g.trees(&mut rng(k + 4), side);
            g.hedges(&mut rng(k + 5), side);
            g.rails(&mut rng(k + 6), side);
            g.tunnel(&mut rng(k + 7), side);
            g.delineators(&mut rng(k + 8), side);
            g.signs(&mut rng(k + 9), side);
            g.bushes(&mut rng(k + 10), side);
        }
        // Families spanning the whole road come after both sides.
        g.markings(&mut rng(40));
        g.gantries(&mut rng(41));
        g.overpasses(&mut rng(42));
        let (prims, counts) = (g.prims, g.counts);
        let mut r = rng(99);
        let mut lanes = rng(100);
        let cars = (0..dynamic)
            .map(|_| {
                let mut c = MovingCar {
                    s0: r.random_range(0.0..frame.len().max(1.0)),
                    lane: params.traffic_lane,
                    speed: r.random_range(6.0..14.0) * if r.random_bool(0.5) { 1.0 } else { -1.0 },
                    length: r.random_range(3.9..4.9),
                    width: r.random_range(1.7..1.9),
                    height: r.random_range(1.4..1.6),
                };
                if !params.traffic_lanes.is_empty() {
                    let l =
                        &params.traffic_lanes[lanes.random_range(0..params.traffic_lanes.len())];
                    c.lane = l.offset;
                    c.speed = c.speed.abs() * if l.oncoming { -1.0 } else { 1.0 };
                }
                c
            })
            .collect();
        let centers: Vec<[f64; 2]> = prims.iter().map(|p| [p.center[0], p.center[1]]).collect();
        let max_radius = prims
            .iter()
            .map(|p| p.footprint_radius())
            .fold(0.0, f64::max);
        Scene {
            params: params.clone(),
            index: Grid::new(&centers, 16.0),
            prims,
            ground,
            path: frame,
            cars,
            counts,
            max_radius,
        }
    }

    /// Features per 100 m of road.
    pub fn density(&self) -> SceneDensity {
        let c = &self.counts;
        let road_m = self.path.len();
        let per = |n: usize| n as f64 * 100.0 / road_m.max(1.0);
        SceneDensity {
            road_m,
            vertical_per_100m: per(c.poles + c.rail_posts + c.delineators),
            poles_per_100m: per(c.poles),
            rail_posts_per_100m: per(c.rail_posts),
            delineators_per_100m: per(c.delineators),
            signs_per_100m: per(c.signs),
            gantries_per_100m: per(c.gantries),
            overpasses_per_100m: per(c.overpasses),
            vegetation_per_100m: per(c.trees + c.bushes),
            trees_per_100m: per(c.trees),
            bushes_per_100m: per(c.bushes),
            paint_m_per_100m: per(c.paint_m),
            primitives_per_100m: per(self.prims.len()),
        }
    }

    /// Calls `f` with the id of every static primitive that may lie within `r` (m) of the
    /// world xy point `p`, in a fixed order.
    pub fn for_each_near(&self, p: [f64; 2], r: f64, f: impl FnMut(u32)) {
        self.index.for_each_near(p, r + self.max_radius, f);
    }

    /// The boxes of the moving cars at time `t` (s), appended to `out`.
    pub fn moving_cars_at(&self, t: f64, out: &mut Vec<Prim>) {
        let len = self.path.len();
        for c in &self.cars {
            let s = (c.s0 + c.speed * t).rem_euclid(len.max(1.0));
            let ([x, y], yaw) = self.path.at(s, c.lane);
            let z = self.ground.height(x, y);
            let yaw = if c.speed < 0.0 {
                yaw + std::f64::consts::PI
            } else {
                yaw
            };
            car_boxes(x, y, z, yaw, c.length, c.width, c.height, out);
        }
    }
}

/// A car as a body, a cabin and four wheels (the gap under the body is what real scans
/// show). Appended to `out`.
#[allow(clippy::too_many_arguments)]
fn car_boxes(x: f64, y: f64, z: f64, yaw: f64, len: f64, wid: f64, hgt: f64, out: &mut Vec<Prim>) {
    let (s, c) = yaw.sin_cos();
    let at = |a: f64, b: f64, zc: f64| [x + c * a - s * b, y + s * a + c * b, z + zc];
    let body_top = 0.45 * hgt + 0.3;
    out.push(Prim::cuboid(
        at(0.0, 0.0, 0.5 * (0.3 + body_top)),
        yaw,
        [len / 2.0, wid / 2.0, 0.5 * (body_top - 0.3)],
        Material::CarPaint,
    ));
    out.push(Prim::cuboid(
        at(-0.08 * len, 0.0, 0.5 * (body_top + hgt)),
        yaw,
        [0.28 * len, wid / 2.0 - 0.08, 0.5 * (hgt - body_top)],
        Material::CarPaint,
    ));
    for (a, b) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        out.push(Prim::cuboid(
            at(a * (len / 2.0 - 0.8), b * (wid / 2.0 - 0.14), 0.27),
            yaw,
            [0.3, 0.12, 0.33],
            Material::Tyre,
        ));
    }
}

struct Gen<'a> {
    p: &'a SceneParams,
    path: &'a PathFrame,
    ground: &'a Ground,
    corridor: &'a Corridor,
    prims: Vec<Prim>,
    counts: FamilyCounts,
}

fn span(r: &mut Pcg64Mcg, s: Span) -> f64 {
    if s[1] > s[0] {
        r.random_range(s[0]..s[1])
    } else {
        s[0]
    }
}

impl Gen<'_> {
    /// Adds the parts if every one keeps clear of the corridor.
    fn place(&mut self, parts: &[Prim]) -> bool {
        self.place_clear(parts, self.p.corridor_half_width)
    }

    /// Adds the parts if every one stays `clearance` (>= the corridor) from the path.
    fn place_clear(&mut self, parts: &[Prim], clearance: f64) -> bool {
        let p = self.p;
        let hw = clearance.max(p.corridor_half_width);
        if parts
            .iter()
            .all(|q| self.corridor.clear(q, hw, p.corridor_height))
        {
            self.prims.extend_from_slice(parts);
            true
        } else {
            false
        }
    }

    fn kerb(&self, side: f64) -> f64 {
        if side > 0.0 {
            self.p.kerb[0]
        } else {
            self.p.kerb[1]
        }
    }

    /// Centre, yaw and ground height of a footprint whose near edge is `off` from the
    /// path at arc length `s`, `depth` deep. The local `-y` face looks at the road.
    fn frame(&self, s: f64, side: f64, off: f64) -> ([f64; 2], f64, f64) {
        let (xy, heading) = self.path.at(s, side * off);
        let yaw = if side > 0.0 {
            heading
        } else {
            heading + std::f64::consts::PI
        };
        (xy, yaw, self.ground.height(xy[0], xy[1]))
    }

    fn buildings(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let b = self.p.buildings.clone();
        if b.density <= 0.0 {
            return;
        }
        let near = b.setback[0].max(self.kerb(side) + 1.5).min(b.setback[1]);
        let mut s = r.random_range(0.0..6.0);
        let mut parts = Vec::new();
        while s < self.path.len() {
            let len = span(r, b.length);
            if !r.random_bool(b.density) {
                s += len;
                continue;
            }
            let u: f64 = r.random();
            let setback = near + (b.setback[1] - near) * u * u;
            let depth = span(r, b.depth);
            let height = span(r, b.height);
            let windows = r.random_bool(b.window_prob);
            // Split into 1-3 parts at different setbacks (recesses, protrusions).
            let n_parts = if r.random_bool(b.recess_prob) {
                r.random_range(2..4)
            } else {
                1
            };
            let salt: u32 = r.random();
            let win = self.window_grid(r, height);
            for attempt in 0..3 {
                parts.clear();
                let shrink = 1.0 - 0.3 * attempt as f64;
                let mut a = s;
                for k in 0..n_parts {
                    let plen = len * shrink / n_parts as f64;
                    let sb = if k == 0 {
                        setback
                    } else {
                        (setback
                            + span(r, b.recess_depth) * if r.random_bool(0.6) { 1.0 } else { -0.6 })
                        .max(near)
                    } + attempt as f64 * 1.5;
                    let ph = if k == 0 {
                        height
                    } else {
                        (height * r.random_range(0.7..1.3)).max(3.0)
                    };
                    let (xy, yaw, z) = self.frame(a + plen / 2.0, side, sb + depth / 2.0);
                    let half = [plen / 2.0, depth / 2.0, (ph + 1.0) / 2.0];
                    let shape = match win {
                        Some(mut w) if windows => {
                            // Centre the window columns on this part.
                            let cols = ((plen - 1.0) / w.pu as f64).floor().max(0.0);
                            w.cols = cols as u16;
                            w.u0 =
                                (-(cols * w.pu as f64) / 2.0 + (w.pu - w.wu) as f64 / 2.0) as f32;
                            w.rows = (((ph - 1.0 - (w.v0 as f64)) / w.pv as f64).floor().max(0.0))
                                as u16;
                            w.v0 -= half[2] as f32;
                            w.salt = salt.wrapping_add(k as u32 * 7919);
                            Shape::Facade(w)
                        }
                        _ => Shape::Cuboid,
                    };
                    parts.push(Prim {
                        shape,
                        center: [xy[0], xy[1], z - 1.0 + half[2]],
                        yaw,
                        half: half.map(|h| h as f32),
                        material: Material::Facade,
                    });
                    a += plen;
                }
                let ps = std::mem::take(&mut parts);
                // Facades keep their minimum setback from every part of the path (the
                // inner side of a bend would otherwise bring a corner close).
                let ok = self.place_clear(&ps, near - 0.5);
                parts = ps;
                if ok {
                    break;
                }
            }
            s += len + span(r, b.gap);
        }
    }

    /// Window grid of a building (local `v0` counted from the ground + 1 m buried).
    fn window_grid(&self, r: &mut Pcg64Mcg, height: f64) -> Option<Windows> {
        if height < 4.0 {
            return None;
        }
        let pu = r.random_range(2.2..4.5);
        let pv = r.random_range(2.8..3.6);
        Some(Windows {
            u0: 0.0,
            pu: pu as f32,
            wu: (pu * r.random_range(0.35..0.7)) as f32,
            cols: 0,
            // Ground floor 2.5-4.5 m high, then floors; +1 m for the buried base.
            v0: (1.0 + r.random_range(2.5..4.5) + pv * 0.2) as f32,
            pv: pv as f32,
            hv: (pv * r.random_range(0.4..0.6)) as f32,
            rows: 0,
            depth: r.random_range(0.12..0.45) as f32,
            salt: 0,
        })
    }

    fn cars(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let c = self.p.cars.clone();
        if c.density <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..5.0);
        let mut parts = Vec::new();
        while s < self.path.len() {
            let van = r.random_bool(c.van_prob);
            let (len, wid, hgt) = if van {
                (
                    r.random_range(5.0..7.5),
                    r.random_range(1.9..2.3),
                    r.random_range(2.0..2.9),
                )
            } else {
                (
                    r.random_range(3.7..4.9),
                    r.random_range(1.65..1.9),
                    r.random_range(1.35..1.6),
                )
            };
            if r.random_bool(c.density) {
                let off = self.kerb(side) - 0.2 - wid / 2.0 - r.random_range(0.0..0.25);
                let (xy, yaw, z) = self.frame(s + len / 2.0, side, off);
                let yaw = yaw
                    + r.random_range(-0.05..0.05)
                    + if r.random_bool(0.5) {
                        0.0
                    } else {
                        std::f64::consts::PI
                    };
                parts.clear();
                car_boxes(xy[0], xy[1], z, yaw, len, wid, hgt, &mut parts);
                let ps = std::mem::take(&mut parts);
                self.place(&ps);
                parts = ps;
            }
            s += len + span(r, c.gap);
        }
    }

    fn poles(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let p = self.p.poles.clone();
        if p.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..p.spacing[1]);
        let mut parts = Vec::new();
        while s < self.path.len() {
            let off = self.kerb(side) + r.random_range(0.3..0.9);
            let (xy, yaw, z) = self.frame(s, side, off);
            let h = span(r, p.height);
            let rad = r.random_range(0.06..0.16);
            parts.clear();
            parts.push(Prim {
                shape: Shape::Cylinder,
                center: [xy[0], xy[1], z - 0.5 + (h + 0.5) / 2.0],
                yaw: 0.0,
                half: [rad as f32, rad as f32, ((h + 0.5) / 2.0) as f32],
                material: Material::Metal,
            });
            let (sy, cy) = yaw.sin_cos();
            // Towards the road is local -y.
            let toward = |d: f64| [xy[0] + sy * d, xy[1] - cy * d];
            if r.random_bool(p.sign_prob) {
                let w = r.random_range(0.5..0.9);
                let hs = r.random_range(0.5..0.9);
                let zc = z + r.random_range(2.2f64..2.8).min(h - hs / 2.0);
                let c = toward(rad + 0.05);
                parts.push(Prim::cuboid(
                    [c[0], c[1], zc],
                    yaw + r.random_range(-0.3..0.3),
                    [w / 2.0, 0.02, hs / 2.0],
                    Material::Sign,
                ));
            }
            if h > self.p.corridor_height + 1.0 && r.random_bool(p.lamp_prob) {
                let arm = r.random_range(1.2..2.5);
                let c = toward(arm / 2.0);
                parts.push(Prim::cuboid(
                    [c[0], c[1], z + h - 0.1],
                    yaw + std::f64::consts::FRAC_PI_2,
                    [arm / 2.0, 0.06, 0.06],
                    Material::Metal,
                ));
                let c = toward(arm - 0.2);
                parts.push(Prim::cuboid(
                    [c[0], c[1], z + h - 0.25],
                    yaw,
                    [0.25, 0.35, 0.1],
                    Material::Metal,
                ));
            }
            let ps = std::mem::take(&mut parts);
            if self.place(&ps) {
                self.counts.poles += 1;
                self.counts.signs += ps.iter().filter(|q| q.material == Material::Sign).count();
            }
            parts = ps;
            s += span(r, p.spacing);
        }
    }

    fn trees(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let t = self.p.trees.clone();
        if t.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..t.spacing[1]);
        while s < self.path.len() {
            if r.random_bool(t.density) {
                let off = self.kerb(side) + span(r, t.offset);
                let (xy, _, z) = self.frame(s, side, off);
                let trunk_h = r.random_range(1.8..3.5);
                let trunk_r = r.random_range(0.1..0.3);
                let trunk = Prim {
                    shape: Shape::Cylinder,
                    center: [xy[0], xy[1], z - 0.3 + (trunk_h + 0.8) / 2.0],
                    yaw: 0.0,
                    half: [
                        trunk_r as f32,
                        trunk_r as f32,
                        ((trunk_h + 0.8) / 2.0) as f32,
                    ],
                    material: Material::Bark,
                };
                if self.place(&[trunk]) {
                    self.counts.trees += 1;
                    let crown = span(r, t.crown);
                    for _ in 0..r.random_range(3..7) {
                        let rx = crown * r.random_range(0.45..0.85);
                        let ry = crown * r.random_range(0.45..0.85);
                        let rz = crown * r.random_range(0.35..0.7);
                        let e = Prim {
                            shape: Shape::Ellipsoid,
                            center: [
                                xy[0] + crown * r.random_range(-0.5..0.5),
                                xy[1] + crown * r.random_range(-0.5..0.5),
                                z + trunk_h + rz * 0.6 + crown * r.random_range(0.0..0.6),
                            ],
                            yaw: r.random_range(0.0..std::f64::consts::TAU),
                            half: [rx as f32, ry as f32, rz as f32],
                            material: Material::Foliage,
                        };
                        self.place(&[e]);
                    }
                }
            }
            s += span(r, t.spacing);
        }
    }

    fn hedges(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let h = self.p.hedges.clone();
        if h.density <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..10.0);
        while s < self.path.len() {
            let stretch: f64 = r.random_range(6.0..30.0);
            if r.random_bool(h.density) {
                let off = span(r, h.offset);
                let height = span(r, h.height);
                let (thick, mat) = if r.random_bool(0.7) {
                    (r.random_range(0.4..0.9), Material::Foliage)
                } else {
                    (r.random_range(0.15..0.3), Material::Concrete)
                };
                // Segments of <= 6 m so the hedge follows curves.
                let n = (stretch / 6.0).ceil();
                for k in 0..n as usize {
                    let seg = stretch / n;
                    let (xy, yaw, z) =
                        self.frame(s + (k as f64 + 0.5) * seg, side, off + thick / 2.0);
                    self.place(&[Prim::cuboid(
                        [xy[0], xy[1], z - 0.3 + (height + 0.3) / 2.0],
                        yaw,
                        [seg / 2.0, thick / 2.0, (height + 0.3) / 2.0],
                        mat,
                    )]);
                }
            }
            s += stretch + r.random_range(1.0..8.0);
        }
    }

    fn rails(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let g = self.p.rails.clone();
        if !g.enabled {
            return;
        }
        let seg = 4.0;
        let mut s = 0.0;
        while s < self.path.len() {
            let (xy, yaw, z) = self.frame(s + seg / 2.0, side, g.offset + 0.05);
            self.place(&[Prim::cuboid(
                [xy[0], xy[1], z + 0.75],
                yaw,
                [seg / 2.0 + 0.02, 0.05, 0.16],
                Material::Metal,
            )]);
            s += seg;
        }
        let mut s = r.random_range(0.0..g.post_spacing);
        let jitter = [1.0 - g.post_jitter, 1.0 + g.post_jitter];
        while s < self.path.len() {
            let (xy, yaw, z) = self.frame(s, side, g.offset + 0.2);
            if self.place(&[Prim::cuboid(
                [xy[0], xy[1], z + 0.3],
                yaw,
                [0.06, 0.08, 0.5],
                Material::Metal,
            )]) {
                self.counts.rail_posts += 1;
            }
            s += g.post_spacing * span(r, jitter);
        }
    }

    fn tunnel(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let t = self.p.tunnel.clone();
        if !t.enabled {
            return;
        }
        let seg = 6.0;
        let mut s = 0.0;
        let mut next_niche = r.random_range(60.0..200.0);
        let mut next_light = r.random_range(0.0..25.0);
        while s < self.path.len() {
            let niche = s > next_niche;
            if niche {
                next_niche = s + r.random_range(120.0..250.0);
                let (xy, yaw, z) = self.frame(s + seg / 2.0, side, t.half_width + 2.0);
                self.place(&[Prim::cuboid(
                    [xy[0], xy[1], z + 1.0],
                    yaw,
                    [seg / 2.0 + 0.6, 0.3, 2.5],
                    Material::Concrete,
                )]);
            } else {
                let (xy, yaw, z) = self.frame(s + seg / 2.0, side, t.half_width + 0.3);
                self.place(&[Prim::cuboid(
                    [xy[0], xy[1], z + (t.height - 0.5) / 2.0],
                    yaw,
                    [seg / 2.0 + 0.02, 0.3, (t.height + 0.5) / 2.0],
                    Material::Concrete,
                )]);
            }
            // Raised walkway along the wall.
            let (xy, yaw, z) = self.frame(s + seg / 2.0, side, t.half_width - 0.8);
            self.place(&[Prim::cuboid(
                [xy[0], xy[1], z - 0.1],
                yaw,
                [seg / 2.0 + 0.02, 0.4, 0.3],
                Material::Concrete,
            )]);
            if side > 0.0 {
                // Ceiling slab over both lanes (above the clearance height).
                let (xy, yaw, z) = self.frame(s + seg / 2.0, side, 0.0);
                self.place(&[Prim::cuboid(
                    [xy[0], xy[1], z + t.height + 0.2],
                    yaw,
                    [seg / 2.0 + 0.02, t.half_width + 0.6, 0.2],
                    Material::Concrete,
                )]);
            }
            while next_light < s + seg {
                let (xy, yaw, z) = self.frame(next_light, side, t.half_width - 0.1);
                self.place(&[Prim::cuboid(
                    [xy[0], xy[1], z + t.height - 1.0],
                    yaw,
                    [0.6, 0.1, 0.1],
                    Material::Metal,
                )]);
                next_light += r.random_range(20.0..30.0);
            }
            s += seg;
        }
    }

    /// World position `lateral` metres left of the path at arc length `s`, the heading
    /// there and the ground height.
    fn across(&self, s: f64, lateral: f64) -> ([f64; 2], f64, f64) {
        let (xy, heading) = self.path.at(s, lateral);
        (xy, heading, self.ground.height(xy[0], xy[1]))
    }

    /// Lays a paint strip `width` wide from arc length `s0` to `s1` at `lateral`, in
    /// pieces short enough that a flat piece stays within a few millimetres of the
    /// sloped and curved ground (its top is always above it, so rays see the paint).
    fn paint(&mut self, s0: f64, s1: f64, lateral: f64, width: f64) {
        let s1 = s1.min(self.path.len());
        let mut a = s0.max(0.0);
        while a < s1 - 0.05 {
            let (p, _, za) = self.across(a, lateral);
            let (q, _, zb) = self.across((a + 1.0).min(self.path.len()), lateral);
            let d = (q[0] - p[0]).hypot(q[1] - p[1]).max(0.5);
            let slope = ((zb - za) / d).abs();
            let piece = (0.01 / slope.max(1e-6)).clamp(0.5, 3.0).min(s1 - a);
            let (xy, yaw, z) = self.across(a + piece / 2.0, lateral);
            // A few millimetres thick, its top just above the ground.
            self.prims.push(Prim::cuboid(
                [xy[0], xy[1], z + 0.0025],
                yaw,
                [piece / 2.0 + 0.01, width / 2.0, 0.0025],
                Material::Paint,
            ));
            a += piece;
        }
        self.counts.paint_m += (s1 - s0.max(0.0)).max(0.0).round() as usize;
    }

    fn markings(&mut self, r: &mut Pcg64Mcg) {
        let m = self.p.markings.clone();
        let len = self.path.len();
        for &off in &m.solid {
            let w = span(r, m.width);
            self.paint(0.0, len, off, w);
        }
        for &off in &m.dashed {
            let w = span(r, m.width);
            let mut s = -r.random_range(0.0..m.dash + m.gap);
            while s < len {
                self.paint(s, s + m.dash, off, w);
                s += m.dash + m.gap;
            }
        }
    }

    fn delineators(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let d = self.p.delineators.clone();
        if d.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..d.spacing[1]);
        while s < self.path.len() {
            let off = self.kerb(side) + span(r, d.offset);
            let (xy, yaw, z) = self.frame(s, side, off);
            let h = span(r, d.height);
            // The post is buried a little; the reflector faces the traffic.
            let post = Prim::cuboid(
                [xy[0], xy[1], z + (h - 0.2) / 2.0],
                yaw,
                [0.05, 0.06, (h + 0.2) / 2.0],
                Material::Concrete,
            );
            let (sy, cy) = yaw.sin_cos();
            let toward = [xy[0] + sy * 0.065, xy[1] - cy * 0.065];
            let reflector = Prim::cuboid(
                [toward[0], toward[1], z + h - 0.12],
                yaw,
                [0.04, 0.005, 0.06],
                Material::Sign,
            );
            if self.place(&[post, reflector]) {
                self.counts.delineators += 1;
            }
            s += span(r, d.spacing);
        }
    }

    fn signs(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let g = self.p.signs.clone();
        if g.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..g.spacing[1]);
        while s < self.path.len() {
            let w = span(r, g.width);
            let h = span(r, g.height);
            let bottom = span(r, g.clearance);
            let near = self.kerb(side) + span(r, g.offset);
            let (xy, heading, z) = self.across(s, side * (near + w / 2.0));
            // The board stands across the road, facing the traffic of its side.
            let yaw = heading + std::f64::consts::FRAC_PI_2;
            let (sy, cy) = yaw.sin_cos();
            let mut parts = vec![Prim::cuboid(
                [xy[0], xy[1], z + bottom + h / 2.0],
                yaw,
                [w / 2.0, 0.04, h / 2.0],
                Material::Sign,
            )];
            let leg_r = r.random_range(0.05..0.1);
            for a in [-1.0, 1.0] {
                let u = a * (w / 2.0 - 0.3).max(0.0);
                let leg_h = bottom + h * 0.8 + 0.5;
                parts.push(Prim {
                    shape: Shape::Cylinder,
                    center: [
                        xy[0] + cy * u + sy * 0.1,
                        xy[1] + sy * u - cy * 0.1,
                        z - 0.5 + leg_h / 2.0,
                    ],
                    yaw: 0.0,
                    half: [leg_r as f32, leg_r as f32, (leg_h / 2.0) as f32],
                    material: Material::Metal,
                });
            }
            if self.place(&parts) {
                self.counts.signs += 1;
            }
            s += span(r, g.spacing);
        }
    }

    fn bushes(&mut self, r: &mut Pcg64Mcg, side: f64) {
        let b = self.p.bushes.clone();
        if b.spacing[1] <= 0.0 || b.density <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..b.spacing[1]);
        while s < self.path.len() {
            if r.random_bool(b.density) {
                let off = self.kerb(side) + span(r, b.offset);
                let (xy, _, z) = self.frame(s, side, off);
                let size = span(r, b.size);
                let parts: Vec<Prim> = (0..r.random_range(1..4))
                    .map(|_| {
                        let rx = size * r.random_range(0.6..1.0);
                        let ry = size * r.random_range(0.6..1.0);
                        let rz = size * r.random_range(0.4..0.7);
                        Prim {
                            shape: Shape::Ellipsoid,
                            center: [
                                xy[0] + size * r.random_range(-0.6..0.6),
                                xy[1] + size * r.random_range(-0.6..0.6),
                                z + rz * 0.7,
                            ],
                            yaw: r.random_range(0.0..std::f64::consts::TAU),
                            half: [rx as f32, ry as f32, rz as f32],
                            material: Material::Foliage,
                        }
                    })
                    .collect();
                if self.place(&parts) {
                    self.counts.bushes += 1;
                }
            }
            s += span(r, b.spacing);
        }
    }

    /// Pieces of a box lying across the road at arc length `s`, from lateral `a` to `b`,
    /// `along` deep and `height` tall with its underside `z0` above the road. Long boxes
    /// are cut so that no primitive's footprint is large (the render lookup grows with
    /// the largest one).
    #[allow(clippy::too_many_arguments)]
    fn span_across(
        &self,
        s: f64,
        a: f64,
        b: f64,
        along: f64,
        z0: f64,
        height: f64,
        material: Material,
        out: &mut Vec<Prim>,
    ) {
        let n = ((b - a).abs() / 12.0).ceil().max(1.0);
        let seg = (b - a) / n;
        let (_, _, road) = self.across(s, 0.0);
        for k in 0..n as usize {
            let (xy, heading, _) = self.across(s, a + (k as f64 + 0.5) * seg);
            out.push(Prim::cuboid(
                [xy[0], xy[1], road + z0 + height / 2.0],
                heading + std::f64::consts::FRAC_PI_2,
                [seg.abs() / 2.0 + 0.01, along / 2.0, height / 2.0],
                material,
            ));
        }
    }

    fn gantries(&mut self, r: &mut Pcg64Mcg) {
        let g = self.p.gantries.clone();
        if g.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..g.spacing[1]);
        while s < self.path.len() {
            let under = span(r, g.height);
            let (left, right) = (g.pillars[0], -g.pillars[1]);
            let mut parts = Vec::new();
            let beam_h = r.random_range(0.6..1.2);
            self.span_across(
                s,
                right - 0.5,
                left + 0.5,
                r.random_range(0.6..1.2),
                under,
                beam_h,
                Material::Metal,
                &mut parts,
            );
            for lateral in [left, right] {
                let (xy, _, z) = self.across(s, lateral);
                let top = self.across(s, 0.0).2 + under + beam_h;
                parts.push(Prim {
                    shape: Shape::Cylinder,
                    center: [xy[0], xy[1], (z - 0.5 + top) / 2.0],
                    yaw: 0.0,
                    half: [0.3, 0.3, ((top - z + 0.5) / 2.0) as f32],
                    material: Material::Metal,
                });
            }
            // Panels side by side over the lanes, in front of the beam (towards the
            // oncoming sensor), never below the clearance height.
            let n = r.random_range(1..=g.max_panels.max(1));
            let room = (left - right - 1.0) / n as f64;
            for k in 0..n {
                let w = (room - 0.4).min(r.random_range(3.0..5.0)).max(0.5);
                let centre = right + 0.5 + (k as f64 + 0.5) * room;
                let h = r.random_range(1.5..2.8);
                let top = under + beam_h + 0.3;
                let z0 = (top - h).max(self.p.corridor_height + 0.3);
                let (_, heading, _) = self.across(s, centre);
                let (sh, ch) = heading.sin_cos();
                let mut panel = Vec::new();
                self.span_across(
                    s,
                    centre - w / 2.0,
                    centre + w / 2.0,
                    0.08,
                    z0,
                    top - z0,
                    Material::Sign,
                    &mut panel,
                );
                for q in &mut panel {
                    q.center[0] -= ch * 0.7;
                    q.center[1] -= sh * 0.7;
                }
                parts.extend(panel);
            }
            if self.place(&parts) {
                self.counts.gantries += 1;
                self.counts.signs += n as usize;
            }
            s += span(r, g.spacing);
        }
    }

    fn overpasses(&mut self, r: &mut Pcg64Mcg) {
        let o = self.p.overpasses.clone();
        if o.spacing[1] <= 0.0 {
            return;
        }
        let mut s = r.random_range(0.0..o.spacing[1]);
        while s < self.path.len() {
            let width = span(r, o.width);
            let length = span(r, o.span);
            let under = span(r, o.clearance);
            let (left, right) = (o.piers[0], -o.piers[1]);
            let mid = (left + right) / 2.0;
            let thick = r.random_range(0.9..1.6);
            let mut parts = Vec::new();
            self.span_across(
                s,
                mid - length / 2.0,
                mid + length / 2.0,
                width,
                under,
                thick,
                Material::Concrete,
                &mut parts,
            );
            // Parapets along both deck edges.
            for e in [-1.0, 1.0] {
                let mut parapet = Vec::new();
                self.span_across(
                    s + e * (width / 2.0 - 0.15),
                    mid - length / 2.0,
                    mid + length / 2.0,
                    0.3,
                    under + thick,
                    1.0,
                    Material::Concrete,
                    &mut parapet,
                );
                parts.extend(parapet);
            }
            let road = self.across(s, 0.0).2;
            let rows = [left, right]
                .into_iter()
                .chain(o.inner_piers.iter().copied());
            for lateral in rows {
                let n_piers = (width / 5.0).ceil().max(1.0) as usize;
                for k in 0..n_piers {
                    let a = s - width / 2.0 + (k as f64 + 0.5) * width / n_piers as f64;
                    let (xy, _, z) = self.across(a, lateral);
                    let top = road + under;
                    parts.push(Prim {
                        shape: Shape::Cylinder,
                        center: [xy[0], xy[1], (z - 0.5 + top) / 2.0],
                        yaw: 0.0,
                        half: [0.45, 0.45, ((top - z + 0.5) / 2.0) as f32],
                        material: Material::Concrete,
                    });
                }
            }
            if self.place(&parts) {
                self.counts.overpasses += 1;
            }
            s += span(r, o.spacing);
        }
    }
}
