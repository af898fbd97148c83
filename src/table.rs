//! The one fixed-capacity hash table and the one voxel key of the crate.
//!
//! [`FixedTable`] (u64 key -> u32 value) is the voxel grid and the neighbour grid of
//! `cloud`, the voxel index of `map` and the vote table of `hough`. [`VoxelKey`] turns a
//! point into the key of its cubic cell for the first three.
//!
//! **Policy when full**: a new key is refused ([`TableFull`]) and the caller counts what it
//! could not store; keys already present still update. The table never grows: all storage
//! is allocated by [`FixedTable::new`].
//!
//! **Key range**: a cell coordinate beyond +-[`VoxelKey::LIMIT`] cells is rejected (`None`),
//! never wrapped, so two cells never share a key; the margin of one cell keeps every +-1
//! neighbour of an accepted cell representable.

use nalgebra::Point3;

/// The key no entry may have: it marks an empty slot.
const EMPTY: u64 = u64::MAX;

/// Slots of a cell block's run in a [`FixedTable::for_cells`] table: 2 x 2 x 2 cells.
const BLOCK_BITS: u32 = 3;
const BLOCK_SLOTS: usize = 1 << BLOCK_BITS;
/// The bits of a [`VoxelKey`] that tell the cells of one block apart: the lowest of each
/// coordinate field.
const CELL_IN_BLOCK: u64 = (1 << (2 * FIELD_BITS)) | (1 << FIELD_BITS) | 1;

/// Fibonacci hashing (Knuth): `k * 2^64 / phi`, whose top bits are the home. The key is
/// first folded onto itself (`k ^ k >> 32`, a bijection) so that its high bits, which a
/// product only carries upwards, also reach the low bits of the product and with them
/// every bit of the home slot.
#[inline]
fn scatter(key: u64) -> u64 {
    (key ^ (key >> 32)).wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// A new key was refused because the table holds `capacity()` entries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TableFull;

impl std::fmt::Display for TableFull {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("fixed table full")
    }
}

impl std::error::Error for TableFull {}

/// Fixed-capacity open-addressing map u64 -> u32.
///
/// - At most `capacity()` entries in the next power of two >= `2 * capacity()` slots: the
///   load factor never exceeds 1/2, so linear probing stays short.
/// - The occupied slots are listed in insertion order: [`clear`](Self::clear) and
///   [`entries`](Self::entries) cost O(entries), not O(slots), and iteration is
///   deterministic (independent of the hash). [`remove`](Self::remove) moves the last
///   entry into the removed one's place in that order, as `Vec::swap_remove` does.
/// - Removal is backward-shift deletion (no tombstones), so lookups never slow down as
///   entries come and go.
/// - Keys are any u64 but `u64::MAX` (the empty mark): inserting it panics, looking it up
///   finds nothing.
///
/// Nothing allocates after [`new`](Self::new).
///
/// Slots are stored as columns (keys, values, list positions): a probe reads only the keys,
/// half the bytes of a whole slot, so the Hough table's keys stay in the L2 cache through
/// the smoothing pass's misses, where whole slots would not (sizes and the measured
/// vote-stage effect: BENCHMARKS.md, "Architecture").
pub struct FixedTable {
    keys: Vec<u64>,
    vals: Vec<u32>,
    /// Index of each occupied slot in `used`.
    pos: Vec<u32>,
    /// Occupied slot indices, in insertion order (swap-removed by `remove`).
    used: Vec<u32>,
    /// `64 - log2(slots)`: the home slot is the top bits of the hash.
    shift: u32,
    mask: usize,
    max_entries: usize,
    /// Keys are [`VoxelKey`]s homed by cell blocks (see [`FixedTable::for_cells`]).
    cells: bool,
}

impl FixedTable {
    /// A table of at most `max_entries` entries; allocates all its storage now.
    pub fn new(max_entries: usize) -> FixedTable {
        // Slot and list indices are u32.
        assert!(
            max_entries <= 1 << 31,
            "FixedTable of {max_entries} entries"
        );
        // At least 2 slots, so the shift stays below 64.
        let size = (2 * max_entries).next_power_of_two().max(2);
        FixedTable {
            keys: vec![EMPTY; size],
            vals: vec![0; size],
            pos: vec![0; size],
            used: Vec::with_capacity(max_entries),
            shift: 64 - size.trailing_zeros(),
            mask: size - 1,
            max_entries,
            cells: false,
        }
    }

    /// A table of at most `max_entries` [`VoxelKey`] keys whose homes keep neighbours
    /// together: the 2 x 2 x 2 cells of a block share a hashed run of 8 slots (one cache
    /// line of keys), each cell at its own offset in it. A neighbour search looks up the
    /// cells around a point, which then miss the cache once a block instead of once a
    /// cell (scattered homes made the first key load of those lookups ICP's hot spot:
    /// BENCHMARKS.md). Any u64 but the empty mark is still a valid key; others just get
    /// no locality.
    pub fn for_cells(max_entries: usize) -> FixedTable {
        // At least two blocks of slots, so the block hash's shift stays below 64.
        let mut t = FixedTable::new(max_entries.max(BLOCK_SLOTS));
        t.cells = true;
        t
    }

    /// Entries the table can hold (fixed at construction).
    pub fn capacity(&self) -> usize {
        self.max_entries
    }

    pub fn len(&self) -> usize {
        self.used.len()
    }

    pub fn is_empty(&self) -> bool {
        self.used.is_empty()
    }

    pub fn is_full(&self) -> bool {
        self.used.len() >= self.max_entries
    }

    /// Removes every entry (O(entries)).
    pub fn clear(&mut self) {
        for &s in &self.used {
            self.keys[s as usize] = EMPTY;
        }
        self.used.clear();
    }

    /// The slot a key's probe starts at: [`scatter`]'s top bits, or for a cell table the
    /// block's run and the cell's offset in it.
    #[inline]
    fn home(&self, key: u64) -> usize {
        if !self.cells {
            return (scatter(key) >> self.shift) as usize;
        }
        // The lowest bit of each coordinate field picks the slot within the block's run.
        let block = key & !CELL_IN_BLOCK;
        let local =
            ((key >> (2 * FIELD_BITS - 2)) & 4) | ((key >> (FIELD_BITS - 1)) & 2) | (key & 1);
        (((scatter(block) >> (self.shift + BLOCK_BITS)) << BLOCK_BITS) | local) as usize
    }

    /// `Ok(slot of key)` or `Err(first empty slot of its probe sequence)`. The table is at
    /// most half full, so an empty slot always ends the probe.
    #[inline]
    fn probe(&self, key: u64) -> Result<usize, usize> {
        let mut s = self.home(key);
        loop {
            let k = self.keys[s];
            // EMPTY first: a lookup of the empty mark itself ends here, finding nothing.
            if k == EMPTY {
                return Err(s);
            }
            if k == key {
                return Ok(s);
            }
            s = (s + 1) & self.mask;
        }
    }

    /// Occupies the empty slot `s` with a new entry; the caller checked `!is_full()`.
    #[inline]
    fn occupy(&mut self, s: usize, key: u64, val: u32) {
        assert!(key != EMPTY, "u64::MAX is not a FixedTable key");
        self.keys[s] = key;
        self.vals[s] = val;
        self.pos[s] = self.used.len() as u32;
        self.used.push(s as u32);
    }

    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        self.probe(key).ok().map(|s| self.vals[s])
    }

    #[inline]
    pub fn get_mut(&mut self, key: u64) -> Option<&mut u32> {
        match self.probe(key) {
            Ok(s) => Some(&mut self.vals[s]),
            Err(_) => None,
        }
    }

    #[inline]
    pub fn contains_key(&self, key: u64) -> bool {
        self.probe(key).is_ok()
    }

    /// Sets `key` to `val`; returns the previous value. A new key when the table is full is
    /// refused (`Err`, nothing changes).
    #[inline]
    pub fn insert(&mut self, key: u64, val: u32) -> Result<Option<u32>, TableFull> {
        match self.probe(key) {
            Ok(s) => Ok(Some(std::mem::replace(&mut self.vals[s], val))),
            Err(_) if self.is_full() => Err(TableFull),
            Err(s) => {
                self.occupy(s, key, val);
                Ok(None)
            }
        }
    }

    /// Adds `n` to the value of `key`, inserting it with value `n` when absent (one probe).
    /// A new key when the table is full is refused (`Err`, nothing changes).
    #[inline]
    pub fn add(&mut self, key: u64, n: u32) -> Result<(), TableFull> {
        match self.probe(key) {
            Ok(s) => {
                self.vals[s] += n;
                Ok(())
            }
            Err(_) if self.is_full() => Err(TableFull),
            Err(s) => {
                self.occupy(s, key, n);
                Ok(())
            }
        }
    }

    /// Removes `key` and returns its value. The last entry (in [`entries`](Self::entries)
    /// order) takes the removed entry's place in that order.
    pub fn remove(&mut self, key: u64) -> Option<u32> {
        let mut hole = self.probe(key).ok()?;
        let val = self.vals[hole];
        let p = self.pos[hole] as usize;
        self.used.swap_remove(p);
        if let Some(&moved) = self.used.get(p) {
            self.pos[moved as usize] = p as u32;
        }
        // Backward shift: walk the cluster after the hole and move back every entry whose
        // home does not lie cyclically in (hole, j], so every probe sequence stays unbroken.
        let mut j = hole;
        loop {
            j = (j + 1) & self.mask;
            let k = self.keys[j];
            if k == EMPTY {
                break;
            }
            let h = self.home(k);
            let stays = if hole <= j {
                hole < h && h <= j
            } else {
                hole < h || h <= j
            };
            if !stays {
                self.keys[hole] = k;
                self.vals[hole] = self.vals[j];
                self.pos[hole] = self.pos[j];
                self.used[self.pos[hole] as usize] = hole as u32;
                hole = j;
            }
        }
        self.keys[hole] = EMPTY;
        Some(val)
    }

    /// (key, value) of every entry, in insertion order (see [`remove`](Self::remove)).
    pub fn entries(&self) -> impl ExactSizeIterator<Item = (u64, u32)> + '_ {
        self.used
            .iter()
            .map(|&s| (self.keys[s as usize], self.vals[s as usize]))
    }
}

const FIELD_BITS: u32 = 21;
const FIELD_OFFSET: i32 = 1 << (FIELD_BITS - 1);

/// The cell of a point in a grid of cubic cells (edge `1 / inv_edge`, one corner at the
/// origin) and its [`FixedTable`] key: the three integer coordinates in 21-bit fields
/// (offset 2^20; bit 63 stays 0, so no key is the table's empty mark).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VoxelKey {
    cell: [i32; 3],
    key: u64,
}

impl VoxelKey {
    /// Largest accepted |cell coordinate|: one cell inside the 21-bit field, so the +-1
    /// neighbours of every accepted cell have keys of their own. The config keeps cropped
    /// clouds inside (`preprocess.max_range` over the smallest cell edge <= 1e6 cells).
    pub const LIMIT: i32 = FIELD_OFFSET - 2;

    /// The cell holding `p`, or `None` when a coordinate is beyond +-[`LIMIT`](Self::LIMIT)
    /// cells or not finite.
    #[inline]
    pub fn of(p: &Point3<f32>, inv_edge: f32) -> Option<VoxelKey> {
        const L: f32 = VoxelKey::LIMIT as f32; // exact: below 2^24
        let axis = |v: f32| {
            let x = v * inv_edge;
            // floor(x) in [-L, L] exactly when x is in [-L, L + 1); NaN is not. Inside,
            // floor by truncation and a correction below zero: `f32::floor` is a libm call
            // on x86-64 without SSE4.1, in the innermost loop of every grid.
            if !(-L..L + 1.0).contains(&x) {
                return None;
            }
            let t = x as i32;
            Some(t - (x < t as f32) as i32)
        };
        let cell = [axis(p.x)?, axis(p.y)?, axis(p.z)?];
        Some(VoxelKey {
            cell,
            key: pack(cell),
        })
    }

    /// The cell of integer coordinates `cell`, or `None` beyond +-[`LIMIT`](Self::LIMIT).
    pub fn from_cell(cell: [i32; 3]) -> Option<VoxelKey> {
        cell.iter()
            .all(|c| (-Self::LIMIT..=Self::LIMIT).contains(c))
            .then(|| VoxelKey {
                cell,
                key: pack(cell),
            })
    }

    /// Integer cell coordinates.
    #[inline]
    pub fn cell(&self) -> [i32; 3] {
        self.cell
    }

    /// The table key.
    #[inline]
    pub fn key(&self) -> u64 {
        self.key
    }

    /// The table key of the cell at offset `d` (each component -1, 0 or 1): always
    /// representable, as accepted cells stay one cell inside the field.
    #[inline]
    pub fn neighbour(&self, d: [i32; 3]) -> u64 {
        debug_assert!(d.iter().all(|v| v.abs() <= 1), "offset {d:?}");
        pack([
            self.cell[0] + d[0],
            self.cell[1] + d[1],
            self.cell[2] + d[2],
        ])
    }
}

/// Packs coordinates within +-(2^20 - 1) (x in the high field, z in the low one).
#[inline]
fn pack(c: [i32; 3]) -> u64 {
    let field = |v: i32| (v + FIELD_OFFSET) as u64;
    (field(c[0]) << (2 * FIELD_BITS)) | (field(c[1]) << FIELD_BITS) | field(c[2])
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn unpack(key: u64) -> [i32; 3] {
        let m = (1u64 << FIELD_BITS) - 1;
        [2 * FIELD_BITS, FIELD_BITS, 0].map(|s| ((key >> s) & m) as i32 - FIELD_OFFSET)
    }

    /// SplitMix64 step: a reproducible stream for the randomised tests.
    fn next(state: &mut u64) -> u64 {
        *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    #[test]
    fn insert_get_and_full_table() {
        let mut t = FixedTable::new(4);
        assert_eq!(t.capacity(), 4);
        for k in 0..4u64 {
            assert_eq!(t.insert(k * 7, k as u32), Ok(None));
        }
        assert!(t.is_full());
        // A new key is refused and changes nothing; existing keys still update.
        assert_eq!(t.insert(1000, 1), Err(TableFull));
        assert_eq!(t.add(1001, 1), Err(TableFull));
        assert_eq!(t.get(1000), None);
        assert_eq!(t.len(), 4);
        assert_eq!(t.insert(7, 10), Ok(Some(1)));
        assert_eq!(t.add(7, 2), Ok(()));
        *t.get_mut(14).unwrap() += 5;
        assert_eq!(t.get(7), Some(12));
        assert_eq!(t.get(14), Some(7));
        assert!(t.contains_key(0) && !t.contains_key(1));
        assert_eq!(t.get_mut(1), None);
        // The empty mark is never found.
        assert_eq!(t.get(EMPTY), None);
        // Insertion order, whatever the hash.
        let e: Vec<_> = t.entries().collect();
        assert_eq!(e, [(0, 0), (7, 12), (14, 7), (21, 3)]);
        // After a removal there is room for one new key.
        assert_eq!(t.remove(14), Some(7));
        assert_eq!(t.add(1000, 1), Ok(()));
        assert_eq!(t.add(1001, 1), Err(TableFull));
    }

    #[test]
    fn zero_capacity_refuses_everything() {
        let mut t = FixedTable::new(0);
        assert_eq!(t.insert(1, 1), Err(TableFull));
        assert_eq!(t.get(1), None);
        assert_eq!(t.remove(1), None);
        assert!(t.is_empty() && t.is_full());
    }

    #[test]
    #[should_panic]
    fn the_empty_mark_is_not_a_key() {
        let _ = FixedTable::new(4).insert(EMPTY, 0);
    }

    #[test]
    fn clear_then_reuse() {
        let mut t = FixedTable::new(100);
        for round in 0..5u64 {
            let keys: Vec<u64> = (0..100).map(|i| i * 31 + round * 1_000_003).collect();
            for (i, &k) in keys.iter().enumerate() {
                assert_eq!(t.insert(k, i as u32), Ok(None));
            }
            assert_eq!(t.insert(u64::MAX - 1, 0), Err(TableFull));
            let e: Vec<_> = t.entries().map(|(k, _)| k).collect();
            assert_eq!(e, keys);
            t.clear();
            assert!(t.is_empty());
            assert!(keys.iter().all(|&k| t.get(k).is_none()));
        }
    }

    /// Random inserts, adds and removals against a `HashMap` (values) and a `Vec` with
    /// `swap_remove` (order), in tables small enough for long collision clusters, plus keys
    /// chosen to share one home slot.
    #[test]
    fn remove_keeps_every_other_key_findable() {
        let cases = [(4usize, 12u64, false), (8, 40, false), (32, 100, false)]
            .into_iter()
            .chain([(8, 24, true), (32, 64, true)]);
        // Both homings; a cell table's keys are cells of a small box, so blocks fill up
        // and the runs of different blocks collide.
        for ((cap, pool, forced), cells) in cases.flat_map(|c| [(c, false), (c, true)]) {
            let mut t = if cells {
                FixedTable::for_cells(cap)
            } else {
                FixedTable::new(cap)
            };
            let cap = t.capacity();
            let mut state = cap as u64 * 1000 + pool + cells as u64;
            let random_key = |state: &mut u64| {
                if cells {
                    // A wider box for the keys that share a home (few cells of a box do).
                    let side = if forced { 32 } else { 8 };
                    let c = |s: &mut u64| (next(s) % side) as i32 - side as i32 / 2;
                    VoxelKey::from_cell([c(state), c(state), c(state)])
                        .unwrap()
                        .key()
                } else {
                    next(state) >> 1
                }
            };
            // The key pool: arbitrary keys, or keys whose home is slot 0 or 1 (one long
            // cluster that wraps around the end of the slot array).
            let keys: Vec<u64> = if forced {
                let last = t.mask;
                let mut seen = std::collections::HashSet::new();
                (0u64..)
                    .take(1_000_000)
                    .map(|_| random_key(&mut state))
                    .filter(|&k| [0, 1, last].contains(&t.home(k)) && seen.insert(k))
                    .take(pool as usize)
                    .collect()
            } else {
                (0..pool).map(|_| random_key(&mut state)).collect()
            };
            assert_eq!(keys.len(), pool as usize, "cap {cap} cells {cells}");
            let mut map: HashMap<u64, u32> = HashMap::new();
            let mut order: Vec<u64> = Vec::new();
            for step in 0..20_000 {
                let k = keys[(next(&mut state) % pool) as usize];
                let r = next(&mut state) % 3;
                if r == 0 {
                    let got = t.remove(k);
                    assert_eq!(got, map.remove(&k), "step {step}");
                    if got.is_some() {
                        let i = order.iter().position(|&x| x == k).unwrap();
                        order.swap_remove(i);
                    }
                } else {
                    let n = (next(&mut state) % 5) as u32;
                    let res = if r == 1 {
                        t.add(k, n).map(|_| ())
                    } else {
                        t.insert(k, n).map(|_| ())
                    };
                    if map.contains_key(&k) {
                        assert_eq!(res, Ok(()));
                        let v = map.get_mut(&k).unwrap();
                        *v = if r == 1 { *v + n } else { n };
                    } else if map.len() < cap {
                        assert_eq!(res, Ok(()));
                        map.insert(k, n);
                        order.push(k);
                    } else {
                        assert_eq!(res, Err(TableFull));
                    }
                }
                assert_eq!(t.len(), map.len());
                for &q in &keys {
                    assert_eq!(t.get(q), map.get(&q).copied(), "step {step} key {q}");
                }
                let e: Vec<_> = t.entries().collect();
                let want: Vec<_> = order.iter().map(|k| (*k, map[k])).collect();
                assert_eq!(e, want, "step {step}");
            }
        }
    }

    #[test]
    fn a_cell_tables_blocks_share_a_run_of_slots() {
        let t = FixedTable::for_cells(1000);
        for base in [[0, 0, 0], [-6, 10, 2], [400, -12, -8]] {
            let homes: Vec<usize> = (0..8)
                .map(|i| {
                    let c = [
                        base[0] + (i >> 2),
                        base[1] + ((i >> 1) & 1),
                        base[2] + (i & 1),
                    ];
                    t.home(VoxelKey::from_cell(c).unwrap().key())
                })
                .collect();
            let run = homes[0] / BLOCK_SLOTS;
            assert!(homes.iter().all(|h| h / BLOCK_SLOTS == run), "{homes:?}");
            let mut offsets: Vec<usize> = homes.iter().map(|h| h % BLOCK_SLOTS).collect();
            offsets.sort();
            assert_eq!(offsets, (0..BLOCK_SLOTS).collect::<Vec<_>>());
        }
        // The next block over starts another run (one of 256 runs: equal by chance only
        // if the hash were broken for these keys).
        let run = |c| t.home(VoxelKey::from_cell(c).unwrap().key()) / BLOCK_SLOTS;
        assert_ne!(run([0, 0, 0]), run([2, 0, 0]));
        assert_ne!(run([0, 0, 0]), run([0, 0, 2]));
    }

    #[test]
    fn no_reallocation_after_new() {
        let mut t = FixedTable::new(1000);
        let (slots, used) = (t.keys.capacity(), t.used.capacity());
        let (ps, pu) = (t.keys.as_ptr(), t.used.as_ptr());
        let mut state = 5;
        for _ in 0..3 {
            for _ in 0..5000 {
                let _ = t.add(next(&mut state) >> 1, 1);
            }
            assert!(t.is_full());
            for k in t.entries().map(|(k, _)| k).take(300).collect::<Vec<_>>() {
                t.remove(k);
            }
            t.clear();
        }
        assert_eq!((t.keys.capacity(), t.used.capacity()), (slots, used));
        assert_eq!((t.keys.as_ptr(), t.used.as_ptr()), (ps, pu));
        // Load <= 1/2.
        assert_eq!(t.keys.len(), 2048);
    }

    #[test]
    fn voxel_key_floors_as_f32_floor() {
        let l = VoxelKey::LIMIT as f32;
        let mut vals = vec![
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -0.5,
            l,
            -l,
            l + 0.999,
            -l + 0.001,
        ];
        for i in -3000..3000 {
            let x = i as f32 * 0.0137;
            vals.extend([
                x,
                x.next_up(),
                x.next_down(),
                i as f32,
                (i as f32).next_down(),
            ]);
        }
        for v in vals {
            let p = Point3::new(v, 0.0, 0.0);
            let want = v.floor();
            let got = VoxelKey::of(&p, 1.0).map(|k| k.cell()[0]);
            let ok = (-l..=l).contains(&want);
            assert_eq!(got, ok.then_some(want as i32), "{v}");
        }
    }

    #[test]
    fn voxel_key_range() {
        let l = VoxelKey::LIMIT;
        assert_eq!(l, (1 << 20) - 2);
        // The edges of the range are accepted, one cell beyond is rejected.
        for (v, ok) in [
            (l as f32 + 0.5, true),
            (-l as f32 + 0.5, true),
            (-l as f32, true),
            (l as f32 + 1.0, false),
            (-l as f32 - 0.5, false),
            (f32::NAN, false),
            (f32::INFINITY, false),
            (f32::NEG_INFINITY, false),
        ] {
            for axis in 0..3 {
                let mut p = Point3::new(0.25f32, -0.25, 3.5);
                p[axis] = v;
                assert_eq!(VoxelKey::of(&p, 1.0).is_some(), ok, "{p:?}");
            }
        }
        for c in [l + 1, -l - 1, i32::MAX, i32::MIN] {
            assert!(VoxelKey::from_cell([0, c, 0]).is_none());
        }
        // Cell edge and rounding towards -inf.
        let k = VoxelKey::of(&Point3::new(0.29, -0.01, 1.2), 1.0 / 0.3).unwrap();
        assert_eq!(k.cell(), [0, -1, 4]);
        assert_eq!(unpack(k.key()), [0, -1, 4]);
        // The 27 neighbours of the corner cells have distinct keys that decode to the
        // neighbour's coordinates and are never the empty mark.
        for corner in [[l, l, l], [-l, -l, -l], [l, -l, 0]] {
            let k = VoxelKey::from_cell(corner).unwrap();
            let mut seen = Vec::new();
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let nk = k.neighbour([dx, dy, dz]);
                        assert_ne!(nk, EMPTY);
                        assert!(nk < 1 << 63);
                        let want = [corner[0] + dx, corner[1] + dy, corner[2] + dz];
                        assert_eq!(unpack(nk), want);
                        if let Some(n) = VoxelKey::from_cell(want) {
                            assert_eq!(n.key(), nk);
                        }
                        seen.push(nk);
                    }
                }
            }
            seen.sort_unstable();
            seen.dedup();
            assert_eq!(seen.len(), 27);
        }
    }
}
