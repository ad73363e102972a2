//! Once warm, a detection tick allocates nothing, with noise and latency on.
//!
//! A counting global allocator (this test binary only) counts allocations
//! made by the test thread.

use formica_sensing::detector::{Detector, DetectorConfig, SensorNoise};
use formica_sensing::footprint::Footprint;
use formica_sensing::fov::{FieldOfView, Pose};
use glam::DVec2;
use protocol::rng::Rng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; the
// counter is a const-initialised thread-local without a destructor, so
// touching it never allocates or re-enters the allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn steady_state_ticks_do_not_allocate() {
    let u = [
        (0.0, 0.0),
        (3.0, 0.0),
        (3.0, 3.0),
        (2.0, 3.0),
        (2.0, 1.0),
        (1.0, 1.0),
        (1.0, 3.0),
        (0.0, 3.0),
    ];
    let obstacles = vec![
        Footprint::axis_box(DVec2::new(1.0, 0.2), DVec2::new(0.36, 0.36))
            .prepare()
            .unwrap(),
        Footprint::axis_box(DVec2::new(1.0, -0.5), DVec2::new(0.36, 0.36))
            .prepare()
            .unwrap(),
        Footprint::Circle {
            center: DVec2::new(0.3, -1.2),
            radius_m: 0.2,
        }
        .prepare()
        .unwrap(),
        Footprint::Polygon(
            u.iter()
                .map(|&(x, y)| DVec2::new(x * 0.3 - 0.45, y * 0.3 + 0.8))
                .collect(),
        )
        .prepare()
        .unwrap(),
    ];
    let config = DetectorConfig {
        fov: FieldOfView::sector(2.2, 2.0).unwrap(),
        robot_radius_m: 0.16,
        robot_diameter_m: 0.32,
        group: true,
    };
    let noise = SensorNoise {
        range_sigma_m: 0.01,
        dropout_probability: 0.1,
        latency_ticks: 3,
    };
    let mut detector = Detector::new(config)
        .unwrap()
        .with_noise(noise, Rng::stream(7, 1))
        .unwrap();
    // The same pose every tick: the counts of regions, pieces and groups
    // repeat, so after warm-up every buffer is big enough.
    let pose = Pose::new(DVec2::new(0.0, 0.0), 0.3);
    let mut published = 0;
    for _ in 0..10 {
        published += detector.detect(pose, &obstacles).circles.len();
    }
    let before = allocations();
    for _ in 0..1000 {
        let d = detector.detect(pose, &obstacles);
        published += d.circles.len();
        assert_eq!(d.regions.len(), 4);
    }
    let after = allocations();
    assert!(published > 1000);
    assert_eq!(
        after - before,
        0,
        "{} allocations in 1000 ticks",
        after - before
    );
}
