//! Run-wide safety figures, one tick at a time: contacts with obstacles,
//! overlaps between robots, the smallest clearance and separation, and how
//! much the agents' safety filter changed their commands.
//!
//! `metrics.json` (from a recording) and the in-memory flights of the
//! property test feed the same [`SafetyTally`], so a generated scenario is
//! judged exactly as a real run is.
//!
//! Cost per tick is O(N · neighbours) at any swarm size: robots are
//! bucketed in a uniform grid whose cells are at least a robot diameter
//! wide, so two circles can only overlap within a 3 × 3 block of cells, and
//! each robot's nearest neighbour is found by searching rings of cells
//! outwards only until no farther ring can hold a closer one.

use std::collections::HashMap;

use glam::DVec2;
use plant_sim::record::Applied;
use protocol::scenario::Scenario;
use protocol::wire::RobotState;
use sensing::footprint::PreparedFootprint;
use serde::Serialize;

/// The `safety` object of `metrics.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Safety {
    /// Ticks on which any robot's circle overlapped a true obstacle footprint.
    pub contacts: u64,
    /// Ticks on which any two robots' circles overlapped.
    pub overlaps: u64,
    /// Smallest robot-circle-to-footprint gap of the run (negative: a
    /// contact); `None` without obstacles.
    pub min_clearance_m: Option<f64>,
    /// Smallest gap between two robots' circles (negative: an overlap);
    /// `None` for a single robot.
    pub min_separation_m: Option<f64>,
    /// Fraction of agent-ticks on which the safety filter changed the
    /// nominal command (correction above 1e-9 m/s).
    pub filter_active_fraction: f64,
    /// Largest |u − u_nominal| of the run (m/s).
    pub max_filter_correction_mps: f64,
}

/// A correction at or below this is the filter leaving the command alone.
pub const FILTER_ACTIVE_MPS: f64 = 1e-9;

/// Accumulates [`Safety`] over the ticks of a run.
#[derive(Debug, Clone)]
pub struct SafetyTally {
    radii: Vec<f64>,
    /// Per robot: smallest clearance so far.
    clearance: Vec<Option<f64>>,
    grid: Grid,
    total: Safety,
    agent_ticks: u64,
    filter_active: u64,
}

/// What one tick showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickSafety {
    /// Smallest gap between two robots this tick (∞ for one robot).
    pub separation_m: f64,
}

impl SafetyTally {
    pub fn new(s: &Scenario) -> Self {
        Self {
            radii: s.agents.iter().map(|a| a.radius_m).collect(),
            clearance: vec![None; s.n_agents()],
            grid: Grid::default(),
            total: Safety::default(),
            agent_ticks: 0,
            filter_active: 0,
        }
    }

    /// Judge one tick: the robots' true states, the true footprints and the
    /// set points the plant applied.
    pub fn tick(
        &mut self,
        states: &[RobotState],
        footprints: &[PreparedFootprint],
        applied: &[Applied],
    ) -> TickSafety {
        for a in applied {
            self.agent_ticks += 1;
            if a.filter_correction_mps > FILTER_ACTIVE_MPS {
                self.filter_active += 1;
            }
            self.total.max_filter_correction_mps = self
                .total
                .max_filter_correction_mps
                .max(a.filter_correction_mps);
        }
        let mut contact = false;
        if !footprints.is_empty() {
            for ((slot, st), r) in self.clearance.iter_mut().zip(states).zip(&self.radii) {
                let c = DVec2::from_array(st.position_m);
                let d = footprints
                    .iter()
                    .map(|fp| fp.distance_to_circle(c, *r))
                    .fold(f64::INFINITY, f64::min);
                contact |= d < 0.0;
                *slot = Some(slot.map_or(d, |m| m.min(d)));
            }
        }
        let separation_m = self.grid.min_gap(states, &self.radii);
        let t = &mut self.total;
        t.contacts += u64::from(contact);
        // Circles overlap when their gap is negative: the same test as
        // `min_separation_m < 0`, so the two figures never disagree.
        t.overlaps += u64::from(separation_m < 0.0);
        if states.len() >= 2 {
            t.min_separation_m = Some(
                t.min_separation_m
                    .map_or(separation_m, |m| m.min(separation_m)),
            );
        }
        TickSafety { separation_m }
    }

    /// Robot `i`'s smallest clearance so far (`None` without obstacles).
    pub fn clearance(&self, i: usize) -> Option<f64> {
        self.clearance[i]
    }

    pub fn finish(&self) -> Safety {
        Safety {
            min_clearance_m: self.clearance.iter().flatten().copied().reduce(f64::min),
            filter_active_fraction: if self.agent_ticks > 0 {
                self.filter_active as f64 / self.agent_ticks as f64
            } else {
                0.0
            },
            ..self.total.clone()
        }
    }
}

/// Up to this many robots, all pairs are cheaper than a grid.
const BRUTE_FORCE_MAX: usize = 32;

/// A uniform grid over one tick's robots, rebuilt each tick in reused
/// buffers.
#[derive(Debug, Clone, Default)]
struct Grid {
    /// (cell, robot), sorted by cell.
    order: Vec<((i64, i64), usize)>,
    /// Cell → range of `order`.
    cells: HashMap<(i64, i64), (usize, usize)>,
}

impl Grid {
    /// Smallest circle-to-circle gap among `states` (∞ for fewer than two).
    fn min_gap(&mut self, states: &[RobotState], radii: &[f64]) -> f64 {
        let n = states.len();
        let pos = |i: usize| DVec2::from_array(states[i].position_m);
        let gap = |i: usize, j: usize| pos(i).distance(pos(j)) - radii[i] - radii[j];
        if n <= BRUTE_FORCE_MAX {
            let mut best = f64::INFINITY;
            for i in 0..n {
                for j in i + 1..n {
                    best = best.min(gap(i, j));
                }
            }
            return best;
        }
        // Cells at least a diameter wide (an overlap is within one cell of
        // each other), and about one robot per cell on average (the ring
        // search below then stops after a ring or two).
        let r_max = radii.iter().copied().fold(0.0, f64::max);
        let (mut lo, mut hi) = (pos(0), pos(0));
        for i in 1..n {
            lo = lo.min(pos(i));
            hi = hi.max(pos(i));
        }
        let extent = hi - lo;
        let cell = (2.0 * r_max)
            .max((extent.x.max(1e-9) * extent.y.max(1e-9) / n as f64).sqrt())
            .max(1e-6);
        let key = |p: DVec2| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
        self.order.clear();
        self.order.extend((0..n).map(|i| (key(pos(i)), i)));
        self.order.sort_unstable();
        self.cells.clear();
        let mut start = 0;
        for k in 1..=n {
            if k == n || self.order[k].0 != self.order[start].0 {
                self.cells.insert(self.order[start].0, (start, k));
                start = k;
            }
        }
        let max_ring = {
            let (a, b) = (key(lo), key(hi));
            (b.0 - a.0).max(b.1 - a.1) + 1
        };
        let mut best = f64::INFINITY;
        for &((cx, cy), i) in &self.order {
            // Ring `ring` holds robots at least `(ring − 1)·cell` from i.
            let mut ring = 0i64;
            while ring <= max_ring {
                if (ring - 1) as f64 * cell - radii[i] - r_max >= best {
                    break;
                }
                for dx in -ring..=ring {
                    for dy in -ring..=ring {
                        if dx.abs() != ring && dy.abs() != ring {
                            continue;
                        }
                        if let Some(&(a, b)) = self.cells.get(&(cx + dx, cy + dy)) {
                            for &(_, j) in &self.order[a..b] {
                                if j > i {
                                    best = best.min(gap(i, j));
                                }
                            }
                        }
                    }
                }
                ring += 1;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::rng::Rng;

    fn states(points: &[[f64; 2]]) -> Vec<RobotState> {
        points
            .iter()
            .map(|p| RobotState {
                position_m: *p,
                ..Default::default()
            })
            .collect()
    }

    fn brute(points: &[[f64; 2]], radii: &[f64]) -> f64 {
        let mut best = f64::INFINITY;
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                let d = DVec2::from_array(points[i]).distance(DVec2::from_array(points[j]));
                best = best.min(d - radii[i] - radii[j]);
            }
        }
        best
    }

    #[test]
    fn the_grid_finds_the_exact_minimum_gap() {
        let mut rng = Rng::new(7);
        let mut grid = Grid::default();
        for n in [33, 100, 500, 1024] {
            // A lattice like a swarm's, jittered, with one far outlier.
            let mut pts: Vec<[f64; 2]> = (0..n)
                .map(|k| {
                    let (x, y) = ((k % 32) as f64 * 0.8, (k / 32) as f64 * 0.8);
                    [x + rng.uniform(-0.2, 0.2), y + rng.uniform(-0.2, 0.2)]
                })
                .collect();
            pts[n - 1] = [500.0, -300.0];
            let radii: Vec<f64> = (0..n).map(|_| rng.uniform(0.1, 0.25)).collect();
            let got = grid.min_gap(&states(&pts), &radii);
            assert_eq!(got, brute(&pts, &radii), "n = {n}");
            // Far apart: the answer is still exact.
            let sparse: Vec<[f64; 2]> = pts.iter().map(|p| [p[0] * 40.0, p[1] * 40.0]).collect();
            assert_eq!(
                grid.min_gap(&states(&sparse), &radii),
                brute(&sparse, &radii)
            );
        }
    }

    #[test]
    fn contacts_and_overlaps_count_ticks() {
        let s = protocol::scenario::Scenario::parse(
            "t.toml",
            "edges = [[0, 1]]\n[[agents]]\nid = 0\nkind = \"ugv\"\nstart_m = [0.0, 0.0]\n[[agents]]\nid = 1\nkind = \"ugv\"\nstart_m = [-1.0, 0.0]\noffset_m = [-1.0, 0.0]\n[goal]\nposition_m = [5.0, 0.0]\n[[obstacles]]\ncircle = { center_m = [3.0, 0.0], radius_m = 0.2 }\n",
        )
        .unwrap();
        let mut scene = sensing::scene::Scene::new(&s).unwrap();
        let fps = scene.at_tick(0).to_vec();
        let mut t = SafetyTally::new(&s);
        let corrected = |c: [f64; 2]| {
            c.map(|c| Applied {
                filter_correction_mps: c,
                ..Default::default()
            })
        };
        // Clear: 1 m apart, 0.68 m gap; 2.84 m to the circle.
        t.tick(
            &states(&[[0.0, 0.0], [-1.0, 0.0]]),
            &fps,
            &corrected([0.0, 0.0]),
        );
        // Robot 0 touches the circle (centre 0.3 m away: gap −0.06 m).
        t.tick(
            &states(&[[2.7, 0.0], [-1.0, 0.0]]),
            &fps,
            &corrected([0.25, 1e-10]),
        );
        // The robots overlap (0.2 m apart: gap −0.12 m).
        let tick = t.tick(
            &states(&[[0.0, 0.0], [0.2, 0.0]]),
            &fps,
            &corrected([0.0, 0.1]),
        );
        assert!((tick.separation_m + 0.12).abs() < 1e-12);
        let f = t.finish();
        assert_eq!((f.contacts, f.overlaps), (1, 1));
        assert!((f.min_clearance_m.unwrap() + 0.06).abs() < 1e-6, "{f:?}");
        assert!((f.min_separation_m.unwrap() + 0.12).abs() < 1e-12);
        assert!(t.clearance(1).unwrap() > 2.0);
        // Two of six agent-ticks corrected; 1e-10 m/s is no correction.
        assert!((f.filter_active_fraction - 2.0 / 6.0).abs() < 1e-12);
        assert_eq!(f.max_filter_correction_mps, 0.25);
    }
}
