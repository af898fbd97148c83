//! Reading a PCD directory allocates nothing per sweep once the reader's scratch has grown
//! to the largest sweep: `PcdSource::fill` and `fill_times` over every DATA kind, counted
//! by a global allocator. Its own test binary, one test, so nothing else allocates while
//! it counts.

use houghlo::pcd::{self, Format};
use houghlo::source::{PcdOptions, PcdSource, SweepSource, Window};

#[global_allocator]
static GLOBAL: houghlo::alloc::CountingAlloc = houghlo::alloc::CountingAlloc;

#[test]
fn reading_pcd_sweeps_allocates_nothing_after_the_first_pass() {
    let dir = tempfile::tempdir().unwrap();
    // Sweeps of different sizes in each kind, with per-point times and a NaN point.
    let mut k = 0;
    for f in [Format::Ascii, Format::Binary, Format::BinaryCompressed] {
        for n in [3000usize, 5000, 4000] {
            let mut pts: Vec<[f32; 4]> = (0..n)
                .map(|i| {
                    let a = i as f32 * 0.003 + k as f32;
                    [20.0 * a.cos(), 20.0 * a.sin(), -1.7, 0.5]
                })
                .collect();
            pts[7][0] = f32::NAN;
            let times: Vec<f32> = (0..n).map(|i| i as f32 * 1e-5).collect();
            let p = dir.path().join(format!("{k:03}.pcd"));
            pcd::write_pcd_timed(&p, &pts, Some(&times), f).unwrap();
            k += 1;
        }
    }
    let mut src = PcdSource::open(dir.path(), &PcdOptions::default(), Window::default()).unwrap();
    let mut buf = vec![[0.0f32; 4]; 6000];
    let mut times = vec![0.0f32; 6000];
    let mut pass = |src: &mut PcdSource| {
        for i in 0..src.len() {
            let f = src.fill(i, &mut buf).unwrap();
            let t = src.fill_times(i, &mut times).unwrap().unwrap();
            assert_eq!(t, f.kept);
            assert!(f.cleaned);
        }
    };
    // The first pass grows the scratch (the counter sees the reader's allocations)...
    let before = houghlo::alloc::snapshot();
    pass(&mut src);
    assert!(houghlo::alloc::snapshot().since(&before).allocs > 0);
    // ... the second reuses it.
    let before = houghlo::alloc::snapshot();
    pass(&mut src);
    let n = houghlo::alloc::snapshot().since(&before).allocs;
    assert_eq!(n, 0, "{n} allocations reading 9 sweeps a second time");
}
