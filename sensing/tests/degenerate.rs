//! Exhaustive aligned cases: obstacle vertices, edges and sector edges on
//! the same lines, the robot on obstacle corners and edges. These are the
//! inputs where clipping and stitching meet exact ties.

use formica_sensing::footprint::{Footprint, signed_area};
use formica_sensing::fov::{FieldOfView, Pose};
use formica_sensing::region::visible_region;
use glam::DVec2;
use std::collections::HashSet;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

fn v(x: f64, y: f64) -> DVec2 {
    DVec2::new(x, y)
}

fn shapes() -> Vec<Vec<DVec2>> {
    let u = [
        (0, 0),
        (3, 0),
        (3, 3),
        (2, 3),
        (2, 1),
        (1, 1),
        (1, 3),
        (0, 3),
    ];
    let l = [(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)];
    let comb = [
        (0, 0),
        (5, 0),
        (5, 2),
        (4, 2),
        (4, 1),
        (3, 1),
        (3, 2),
        (2, 2),
        (2, 1),
        (1, 1),
        (1, 2),
        (0, 2),
    ];
    let square = [(0, 0), (2, 0), (2, 2), (0, 2)];
    [&u[..], &l[..], &comb[..], &square[..]]
        .iter()
        .map(|s| {
            s.iter()
                .map(|&(x, y)| v(x as f64 * 0.5 - 0.5, y as f64 * 0.5 - 0.5))
                .collect()
        })
        .collect()
}

fn key(p: DVec2) -> [u64; 2] {
    [(p.x + 0.0).to_bits(), (p.y + 0.0).to_bits()]
}

fn grid_area(f: &[DVec2], fov: &FieldOfView, pose: &Pose) -> f64 {
    let n = 300;
    let (lo, hi) = (v(-0.6, -0.6), v(2.1, 1.1));
    let h = (hi - lo) / n as f64;
    let mut count = 0;
    for i in 0..n {
        for j in 0..n {
            let p = lo + v((i as f64 + 0.5) * h.x, (j as f64 + 0.5) * h.y);
            if inside(f, p) && fov.contains(pose, p) {
                count += 1;
            }
        }
    }
    count as f64 * h.x * h.y
}

fn inside(poly: &[DVec2], p: DVec2) -> bool {
    let mut c = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x) {
            c = !c;
        }
    }
    c
}

#[test]
fn aligned_cases_keep_their_invariants() {
    let fovs = [
        FieldOfView::disc(1.0).unwrap(),
        FieldOfView::sector(1.5, FRAC_PI_4).unwrap(),
        FieldOfView::sector(1.5, FRAC_PI_2).unwrap(),
        FieldOfView::sector(1.5, 3.0 * FRAC_PI_4).unwrap(),
        FieldOfView::sector(1.5, PI).unwrap(),
    ];
    let mut checked = 0;
    for shape in shapes() {
        let footprint = Footprint::Polygon(shape.clone()).prepare().unwrap();
        for fov in &fovs {
            for ix in -1..=4 {
                for iy in -1..=2 {
                    for k in 0..8 {
                        let pose = Pose::new(
                            v(ix as f64 * 0.5 - 0.5, iy as f64 * 0.5 - 0.5),
                            k as f64 * FRAC_PI_4,
                        );
                        let clip = fov.clip_region(&pose);
                        let Some(r) = visible_region(0, &footprint, &clip) else {
                            continue;
                        };
                        checked += 1;
                        let total: f64 = r.pieces.iter().map(|p| signed_area(p)).sum();
                        assert!((total - r.area_m2).abs() < 1e-9, "{pose:?} {fov:?}");
                        let mut edges = HashSet::new();
                        for piece in &r.pieces {
                            assert!(signed_area(piece) > 0.0);
                            for i in 0..piece.len() {
                                edges.insert((key(piece[i]), key(piece[(i + 1) % piece.len()])));
                            }
                        }
                        for piece in &r.pieces {
                            for i in 0..piece.len() {
                                let rev = (key(piece[(i + 1) % piece.len()]), key(piece[i]));
                                assert!(
                                    !edges.contains(&rev),
                                    "shared edge: {pose:?} {fov:?} {:?}",
                                    r.pieces
                                );
                            }
                        }
                        for p in r.vertices() {
                            assert!(p.distance(pose.position) <= fov.range_m() + 1e-9);
                        }
                        let estimate = grid_area(&shape, fov, &pose);
                        assert!(
                            (estimate - r.area_m2).abs() < 0.02,
                            "{pose:?} {fov:?}: {} vs grid {estimate}",
                            r.area_m2
                        );
                    }
                }
            }
        }
    }
    assert!(checked > 500, "{checked}");
}
