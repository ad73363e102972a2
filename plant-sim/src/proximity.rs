//! Which robots are within sensing range of each other: a uniform grid of
//! cells one range wide, so finding a robot's neighbours looks at nine cells
//! and costs O(robots nearby), not O(N) — the whole swarm O(N · nearby) a
//! tick up to 1024 robots.
//!
//! Pure: rebuilt from the tick's true states, no IPC, no clock. The result
//! is deterministic: neighbours are ordered by distance, ties by id.

use protocol::wire::{MAX_NEARBY, Nearby, RobotState};

/// A grid over one tick's robot positions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Proximity {
    range_m: f64,
    /// (cell x, cell y, robot) sorted: a cell's robots are one run.
    cells: Vec<(i64, i64, u32)>,
    /// Scratch for one query: (distance², robot).
    found: Vec<(f64, u32)>,
}

impl Proximity {
    /// An empty grid for neighbours within `range_m` (a non-positive or
    /// non-finite range finds nobody).
    pub fn new(range_m: f64) -> Self {
        Self {
            range_m: if range_m.is_finite() {
                range_m.max(0.0)
            } else {
                0.0
            },
            cells: Vec::new(),
            found: Vec::new(),
        }
    }

    fn cell(&self, p: [f64; 2]) -> (i64, i64) {
        // Saturating float→int casts: coordinates far outside any scenario
        // land in the edge cells instead of wrapping.
        (
            (p[0] / self.range_m).floor() as i64,
            (p[1] / self.range_m).floor() as i64,
        )
    }

    /// Index this tick's positions.
    pub fn rebuild(&mut self, states: &[RobotState]) {
        self.cells.clear();
        if self.range_m <= 0.0 {
            return;
        }
        for (i, s) in states.iter().enumerate() {
            let (cx, cy) = self.cell(s.position_m);
            self.cells.push((cx, cy, i as u32));
        }
        self.cells.sort_unstable();
    }

    /// Robot `i`'s nearest neighbours within range (up to [`MAX_NEARBY`]),
    /// written to `out`; returns how many. `radius[j]` is robot j's radius.
    pub fn nearby(
        &mut self,
        states: &[RobotState],
        radius: impl Fn(usize) -> f64,
        i: usize,
        out: &mut [Nearby; MAX_NEARBY],
    ) -> usize {
        self.found.clear();
        if self.range_m <= 0.0 || i >= states.len() {
            return 0;
        }
        let me = &states[i];
        let (cx, cy) = self.cell(me.position_m);
        let r2 = self.range_m * self.range_m;
        for dx in -1..=1i64 {
            let x = cx.saturating_add(dx);
            for dy in -1..=1i64 {
                let y = cy.saturating_add(dy);
                let start = self.cells.partition_point(|c| (c.0, c.1) < (x, y));
                for &(ex, ey, j) in &self.cells[start..] {
                    if (ex, ey) != (x, y) {
                        break;
                    }
                    if j as usize == i {
                        continue;
                    }
                    let o = &states[j as usize];
                    let d = [
                        o.position_m[0] - me.position_m[0],
                        o.position_m[1] - me.position_m[1],
                    ];
                    let d2 = d[0] * d[0] + d[1] * d[1];
                    if d2 <= r2 {
                        self.found.push((d2, j));
                    }
                }
            }
        }
        self.found
            .sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let n = self.found.len().min(MAX_NEARBY);
        for (slot, &(_, j)) in out.iter_mut().zip(&self.found[..n]) {
            let o = &states[j as usize];
            *slot = Nearby {
                agent: j,
                flags: 0,
                rel_position_m: [
                    o.position_m[0] - me.position_m[0],
                    o.position_m[1] - me.position_m[1],
                ],
                rel_velocity_mps: [
                    o.velocity_mps[0] - me.velocity_mps[0],
                    o.velocity_mps[1] - me.velocity_mps[1],
                ],
                radius_m: radius(j as usize),
            };
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64) -> RobotState {
        RobotState {
            position_m: [x, y],
            ..Default::default()
        }
    }

    /// Brute force over all pairs: what the grid must agree with.
    fn brute(states: &[RobotState], range: f64, i: usize) -> Vec<u32> {
        let mut v: Vec<(f64, u32)> = (0..states.len())
            .filter(|&j| j != i)
            .map(|j| {
                let d = [
                    states[j].position_m[0] - states[i].position_m[0],
                    states[j].position_m[1] - states[i].position_m[1],
                ];
                (d[0] * d[0] + d[1] * d[1], j as u32)
            })
            .filter(|(d2, _)| *d2 <= range * range)
            .collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        v.into_iter().take(MAX_NEARBY).map(|(_, j)| j).collect()
    }

    #[test]
    fn the_grid_finds_what_brute_force_finds() {
        let mut rng = protocol::rng::Rng::new(7);
        let states: Vec<RobotState> = (0..300)
            .map(|_| at(rng.uniform(-8.0, 8.0), rng.uniform(-8.0, 8.0)))
            .collect();
        let mut grid = Proximity::new(2.2);
        grid.rebuild(&states);
        let mut out = [Nearby::default(); MAX_NEARBY];
        for i in 0..states.len() {
            let n = grid.nearby(&states, |_| 0.2, i, &mut out);
            let got: Vec<u32> = out[..n].iter().map(|o| o.agent).collect();
            assert_eq!(got, brute(&states, 2.2, i), "robot {i}");
        }
    }

    #[test]
    fn relative_values_and_radius_are_the_neighbours() {
        let mut a = at(1.0, 1.0);
        a.velocity_mps = [0.1, 0.0];
        let mut b = at(2.0, 1.5);
        b.velocity_mps = [0.0, 0.3];
        let states = [a, b, at(10.0, 10.0)];
        let mut grid = Proximity::new(2.2);
        grid.rebuild(&states);
        let mut out = [Nearby::default(); MAX_NEARBY];
        assert_eq!(grid.nearby(&states, |j| j as f64, 0, &mut out), 1);
        assert_eq!(out[0].agent, 1);
        assert_eq!(out[0].rel_position_m, [1.0, 0.5]);
        assert_eq!(out[0].rel_velocity_mps, [-0.1, 0.3]);
        assert_eq!(out[0].radius_m, 1.0);
        assert_eq!(grid.nearby(&states, |_| 0.2, 2, &mut out), 0);
    }

    #[test]
    fn no_range_and_huge_coordinates_find_nobody_without_panicking() {
        let states = [at(0.0, 0.0), at(0.1, 0.0), at(1e308, -1e308)];
        let mut none = Proximity::new(0.0);
        none.rebuild(&states);
        let mut out = [Nearby::default(); MAX_NEARBY];
        assert_eq!(none.nearby(&states, |_| 0.2, 0, &mut out), 0);
        let mut grid = Proximity::new(2.2);
        grid.rebuild(&states);
        assert_eq!(grid.nearby(&states, |_| 0.2, 2, &mut out), 0);
        assert_eq!(grid.nearby(&states, |_| 0.2, 0, &mut out), 1);
    }
}
