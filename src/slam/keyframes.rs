//! Keyframes: which sweeps the back end keeps, and the fixed-capacity store that keeps
//! them.
//!
//! A sweep becomes a keyframe when the odometry moved `loop.keyframe_distance` m or turned
//! `loop.keyframe_rotation` deg since the last keyframe (the first sweep is one). A
//! keyframe holds its odometry pose, its current map-frame pose (the pose graph's), a copy
//! of the sweep as the odometry voxelised it (at most `loop.keyframe_points` points, an
//! even stride beyond) and its Scan Context.
//!
//! The store allocates its `loop.max_keyframes` slots, each with room for
//! `loop.keyframe_points` points, once. When it is full, every second keyframe of the
//! older half is dropped, except the first keyframe and the keyframes a loop edge anchors:
//! the older half is where the trajectory is already corrected and revisits find a
//! neighbour a few metres on, while the recent keyframes are what the next revisit of a
//! new place needs. Thinning keeps the trajectory's whole extent (refusing new keyframes
//! would stop closures on the rest of a long drive) and the closures found. When every
//! droppable keyframe is an anchor, the new keyframe is refused.

use crate::RawPoint;
use crate::cloud::Point;
use crate::config::Loop;
use crate::geometry::Pose;
use crate::slam::descriptor::ScanContext;

/// One keyframe (see the module documentation).
#[derive(Clone, Debug)]
pub struct Keyframe {
    /// Keyframe number, from 0, in the order they were made (never reused).
    pub id: u64,
    /// Index of its sweep in the stream.
    pub sweep: usize,
    /// Odometry pose (odom <- sensor).
    pub odom: Pose,
    /// Current map-frame pose (map <- sensor): the pose graph's, or the odometry's carried
    /// by the last correction.
    pub pose: Pose,
    /// Distance (m) the odometry travelled from the first sweep to this one.
    pub travelled: f64,
    /// The sweep's voxelised points (sensor frame), reflectance 0.
    pub points: Vec<RawPoint>,
    /// The sweep's Scan Context, computed from all of its points.
    pub descriptor: ScanContext,
    /// A loop edge ends here: thinning keeps it.
    pub anchored: bool,
}

/// When a sweep is a keyframe: `loop.keyframe_distance` m or `loop.keyframe_rotation`
/// deg from the last one (the store's, or the last handed to [`super::Background`]).
#[derive(Clone, Copy, Debug)]
pub struct Spacing {
    distance: f64,
    /// Radians.
    rotation: f64,
}

impl Spacing {
    /// The spacing of `cfg` (`[loop]`).
    pub fn new(cfg: &Loop) -> Spacing {
        Spacing {
            distance: cfg.keyframe_distance,
            rotation: cfg.keyframe_rotation.to_radians(),
        }
    }

    /// Whether odometry pose `odom` is a keyframe after the keyframe at `last` (always,
    /// with none before it).
    pub fn is_due(&self, last: Option<&Pose>, odom: &Pose) -> bool {
        last.is_none_or(|last| {
            let d = last.inverse() * odom;
            d.translation.vector.norm() >= self.distance || d.rotation.angle() >= self.rotation
        })
    }
}

/// The keyframe store (see the module documentation).
pub struct KeyframeStore {
    slots: Vec<Keyframe>,
    /// Slot indices in time order.
    order: Vec<usize>,
    free: Vec<usize>,
    spacing: Spacing,
    points: usize,
    next_id: u64,
    /// Keyframes dropped by thinning.
    pub thinned: usize,
    /// Keyframes refused because the store was full and could not be thinned.
    pub refused: usize,
}

impl KeyframeStore {
    /// Allocates every slot (`max_keyframes` x `keyframe_points` points).
    pub fn new(cfg: &Loop) -> KeyframeStore {
        let n = cfg.max_keyframes;
        let slot = |_| Keyframe {
            id: 0,
            sweep: 0,
            odom: Pose::identity(),
            pose: Pose::identity(),
            travelled: 0.0,
            points: Vec::with_capacity(cfg.keyframe_points),
            descriptor: ScanContext::default(),
            anchored: false,
        };
        KeyframeStore {
            slots: (0..n).map(slot).collect(),
            order: Vec::with_capacity(n),
            free: (0..n).rev().collect(),
            spacing: Spacing::new(cfg),
            points: cfg.keyframe_points,
            next_id: 0,
            thinned: 0,
            refused: 0,
        }
    }

    /// Keyframes stored.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// No keyframe stored.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Slots allocated (`loop.max_keyframes`).
    pub fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// The keyframes in time order.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &Keyframe> + ExactSizeIterator {
        self.order.iter().map(|&s| &self.slots[s])
    }

    /// The `i`-th keyframe in time order.
    pub fn get(&self, i: usize) -> &Keyframe {
        &self.slots[self.order[i]]
    }

    /// The `i`-th keyframe in time order, to change.
    pub fn get_mut(&mut self, i: usize) -> &mut Keyframe {
        &mut self.slots[self.order[i]]
    }

    /// The newest keyframe.
    pub fn last(&self) -> Option<&Keyframe> {
        self.order.last().map(|&s| &self.slots[s])
    }

    /// Position (time order) of keyframe `id`, if it is still stored.
    pub fn position(&self, id: u64) -> Option<usize> {
        // Ids increase along `order`.
        self.order
            .binary_search_by_key(&id, |&s| self.slots[s].id)
            .ok()
    }

    /// Whether a sweep at odometry pose `odom` is a keyframe: the first, or far enough
    /// (distance or rotation) from the last.
    pub fn is_due(&self, odom: &Pose) -> bool {
        self.spacing.is_due(self.last().map(|k| &k.odom), odom)
    }

    /// Stores a keyframe: `points` (sensor frame) copied with an even stride down to the
    /// slot's capacity, its descriptor computed from all of them. Thins the store first
    /// when it is full; returns the new keyframe's position, or `None` when it was refused.
    /// Allocates nothing.
    pub fn insert(
        &mut self,
        sweep: usize,
        odom: &Pose,
        pose: &Pose,
        travelled: f64,
        points: &[Point],
    ) -> Option<usize> {
        if self.free.is_empty() && !self.thin() {
            self.refused += 1;
            return None;
        }
        let slot = self.free.pop().expect("a slot was freed above");
        let kf = &mut self.slots[slot];
        kf.id = self.next_id;
        kf.sweep = sweep;
        kf.odom = *odom;
        kf.pose = *pose;
        kf.travelled = travelled;
        kf.anchored = false;
        kf.descriptor.compute(points);
        kf.points.clear();
        let stride = points.len().div_ceil(self.points).max(1);
        kf.points.extend(
            points
                .iter()
                .step_by(stride)
                .take(self.points)
                .map(|p| [p.x, p.y, p.z, 0.0]),
        );
        self.next_id += 1;
        self.order.push(slot);
        Some(self.order.len() - 1)
    }

    /// Drops every second keyframe of the older half that is not the first nor an anchor;
    /// false when none could be dropped.
    fn thin(&mut self) -> bool {
        let half = self.order.len() / 2;
        let mut kept = 0;
        let mut dropped = 0;
        for i in 0..self.order.len() {
            let s = self.order[i];
            let droppable = i > 0 && i < half && i % 2 == 1 && !self.slots[s].anchored;
            if droppable {
                self.free.push(s);
                dropped += 1;
            } else {
                self.order[kept] = s;
                kept += 1;
            }
        }
        self.order.truncate(kept);
        self.thinned += dropped;
        dropped > 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn at(x: f64, yaw_deg: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
        )
    }

    fn cfg(max: usize) -> Loop {
        Loop {
            max_keyframes: max,
            keyframe_points: 100,
            keyframe_distance: 2.0,
            keyframe_rotation: 20.0,
            ..Loop::default()
        }
    }

    #[test]
    fn selection_by_distance_and_rotation() {
        let mut s = KeyframeStore::new(&cfg(8));
        assert!(s.is_due(&at(0.0, 0.0)));
        s.insert(0, &at(0.0, 0.0), &at(0.0, 0.0), 0.0, &[]).unwrap();
        assert!(!s.is_due(&at(1.9, 0.0)));
        assert!(s.is_due(&at(2.0, 0.0)));
        assert!(!s.is_due(&at(0.5, 19.0)));
        assert!(s.is_due(&at(0.5, 21.0)));
    }

    #[test]
    fn points_are_capped_by_an_even_stride() {
        let mut s = KeyframeStore::new(&cfg(4));
        let pts: Vec<Point> = (0..1000).map(|i| Point::new(i as f32, 0.0, 0.0)).collect();
        s.insert(0, &at(0.0, 0.0), &at(0.0, 0.0), 0.0, &pts)
            .unwrap();
        let kf = s.get(0);
        assert_eq!(kf.points.len(), 100);
        assert_eq!((kf.points[0][0], kf.points[99][0]), (0.0, 990.0));
        assert_eq!(kf.points.capacity(), 100, "the slot was not grown");
    }

    #[test]
    fn a_full_store_thins_its_older_half_and_keeps_anchors() {
        let mut s = KeyframeStore::new(&cfg(8));
        for i in 0..8 {
            let p = at(2.0 * i as f64, 0.0);
            s.insert(i, &p, &p, 2.0 * i as f64, &[]).unwrap();
        }
        s.get_mut(1).anchored = true;
        let p = at(16.0, 0.0);
        s.insert(8, &p, &p, 16.0, &[]).unwrap();
        let ids: Vec<u64> = s.iter().map(|k| k.id).collect();
        // Older half = positions 0..4: 1 is anchored, 3 goes.
        assert_eq!(ids, vec![0, 1, 2, 4, 5, 6, 7, 8]);
        assert_eq!((s.thinned, s.len(), s.capacity()), (1, 8, 8));
        assert_eq!(s.position(4), Some(3));
        assert_eq!(s.position(3), None);
    }

    #[test]
    fn a_store_of_anchors_refuses() {
        let mut s = KeyframeStore::new(&cfg(4));
        for i in 0..4 {
            let p = at(2.0 * i as f64, 0.0);
            s.insert(i, &p, &p, 0.0, &[]).unwrap();
            s.get_mut(i).anchored = true;
        }
        let p = at(9.0, 0.0);
        assert_eq!(s.insert(4, &p, &p, 0.0, &[]), None);
        assert_eq!((s.refused, s.len()), (1, 4));
    }
}
