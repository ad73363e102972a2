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

/// An outline and the grid cells it covers.
type Shape = (Vec<DVec2>, Vec<(i32, i32)>);

/// Rectilinear shapes on a 0.5 m grid: outline and the grid cells it
/// covers (for an area check that does not go through the convex
/// decomposition or the stitching).
fn shapes() -> Vec<Shape> {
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
    let u_cells: Vec<(i32, i32)> = (0..3)
        .flat_map(|x| (0..3).map(move |y| (x, y)))
        .filter(|&(x, y)| !(x == 1 && y >= 1))
        .collect();
    let l = [(0, 0), (3, 0), (3, 1), (1, 1), (1, 3), (0, 3)];
    let l_cells = vec![(0, 0), (1, 0), (2, 0), (0, 1), (0, 2)];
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
    let mut comb_cells: Vec<(i32, i32)> = (0..5).map(|x| (x, 0)).collect();
    comb_cells.extend([(0, 1), (2, 1), (4, 1)]);
    let square = [(0, 0), (2, 0), (2, 2), (0, 2)];
    let square_cells = vec![(0, 0), (1, 0), (0, 1), (1, 1)];
    [
        (&u[..], u_cells),
        (&l[..], l_cells),
        (&comb[..], comb_cells),
        (&square[..], square_cells),
    ]
    .into_iter()
    .map(|(outline, cells)| (outline.iter().map(|&(x, y)| grid(x, y)).collect(), cells))
    .collect()
}

fn grid(x: i32, y: i32) -> DVec2 {
    v(x as f64 * 0.5 - 0.5, y as f64 * 0.5 - 0.5)
}

fn key(p: DVec2) -> [u64; 2] {
    [(p.x + 0.0).to_bits(), (p.y + 0.0).to_bits()]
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
    for (shape, cells) in shapes() {
        let footprint = Footprint::Polygon(shape).prepare().unwrap();
        let cells: Vec<_> = cells
            .iter()
            .map(|&(x, y)| {
                Footprint::axis_box(grid(x, y) + v(0.25, 0.25), v(0.5, 0.5))
                    .prepare()
                    .unwrap()
            })
            .collect();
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
                        let by_cells: f64 = cells
                            .iter()
                            .filter_map(|c| visible_region(0, c, &clip))
                            .map(|c| c.area_m2)
                            .sum();
                        assert!(
                            (by_cells - r.area_m2).abs() < 1e-8,
                            "{pose:?} {fov:?}: {} vs cells {by_cells}",
                            r.area_m2
                        );
                    }
                }
            }
        }
    }
    assert!(checked > 500, "{checked}");
}
