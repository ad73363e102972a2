//! Seeded scenario generator: the kind of scenario a new user writes from
//! the README's key reference, many times over, to judge obstacle
//! avoidance on cases nobody tuned it for.
//!
//! Each seed gives one scenario: a formation of 3–7 robots (UGVs, UAVs or
//! both) in one of five shapes — abreast, V, wedge, column (a chain: each
//! follows the one ahead), queue (single file, each following the master)
//! — sent to a goal 7–10 m away on a random heading, with 1–3 obstacles
//! (boxes, circles, non-convex polygons; sometimes one that walks across
//! the course; sometimes two facing each other across a gap) on or near
//! the course. Even seeds keep the default sector camera, odd ones set
//! `fov = "disc"`.
//!
//! The generator writes scenario TOML and loads it through
//! [`crate::validate::parse`], the loader `formica run` uses, so an
//! obstacle on a start, the goal or a final slot is refused exactly as a
//! user's file would be; a refused draw is counted and drawn again.

use std::f64::consts::PI;
use std::fmt::Write as _;

use protocol::rng::Rng;
use protocol::scenario::Scenario;
use sensing::footprint::PreparedFootprint;
use sensing::scene::Scene;

/// Formation shapes the generator draws from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Abreast,
    V,
    Wedge,
    Column,
    Queue,
}

impl Shape {
    pub const ALL: [Shape; 5] = [
        Shape::Abreast,
        Shape::V,
        Shape::Wedge,
        Shape::Column,
        Shape::Queue,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Shape::Abreast => "abreast",
            Shape::V => "v",
            Shape::Wedge => "wedge",
            Shape::Column => "column",
            Shape::Queue => "queue",
        }
    }
}

/// One generated scenario.
#[derive(Debug, Clone)]
pub struct Generated {
    pub shape: Shape,
    /// Draws the loader refused before this one.
    pub rejected: u32,
    pub text: String,
    pub scenario: Scenario,
}

/// Most draws per seed before giving up (never reached in practice: about
/// one draw in ten is refused).
const MAX_DRAWS: u64 = 100;

/// The scenario of `seed`: the first draw the loader accepts.
pub fn generate(seed: u64) -> Result<Generated, String> {
    let mut last_error = String::new();
    for draw in 0..MAX_DRAWS {
        let (shape, text) = draw_text(seed, draw);
        match crate::validate::parse(&format!("generated-{seed}.toml"), &text) {
            Ok(scenario) if walks_into_another(&scenario) => {
                last_error = "a moving obstacle walks into another obstacle".into();
            }
            Ok(scenario) => {
                return Ok(Generated {
                    shape,
                    rejected: draw as u32,
                    text,
                    scenario,
                });
            }
            Err(e) => last_error = e,
        }
    }
    Err(format!(
        "seed {seed}: every one of {MAX_DRAWS} draws was refused; the last: {last_error}"
    ))
}

/// The gap between two footprints (negative: they overlap). Between two
/// polygons that do not cross, the nearest points include a vertex of one
/// of them, so each outline's vertices are measured against the other.
fn footprint_gap(a: &PreparedFootprint, b: &PreparedFootprint) -> f64 {
    let one_way = |p: &PreparedFootprint, q: &PreparedFootprint| {
        p.ring()
            .iter()
            .map(|&v| q.signed_distance(v))
            .fold(f64::INFINITY, f64::min)
    };
    one_way(a, b).min(one_way(b, a))
}

/// Whether a moving obstacle's walk takes it through another obstacle, or
/// so near one that no robot fits between them. No real obstacle walks
/// through another, and a robot caught between the two is crushed whatever
/// it does: such a draw is not a reasonable scenario (seed 1326 of the first
/// generator walked an L through a box the formation was passing). The
/// walk is followed through the plant's own [`Scene`], every 0.1 s of one
/// period (there and back when it repeats).
fn walks_into_another(s: &Scenario) -> bool {
    let Ok(mut scene) = Scene::new(s) else {
        return false;
    };
    let room = 2.0 * (s.sensing.robot_radius_m + s.sensing.margin_m);
    let period_s = s
        .obstacles
        .iter()
        .filter_map(|o| o.motion.as_ref())
        .map(|m| {
            let length: f64 = m
                .points_m
                .windows(2)
                .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
                .sum();
            let legs = if m.repeat { 2.0 } else { 1.0 };
            legs * length / m.speed_mps
        })
        .fold(0.0, f64::max);
    let stride = (0.1 / s.dt_s).round().max(1.0) as u64;
    let ticks = (period_s / s.dt_s).ceil() as u64;
    (0..=ticks).step_by(stride as usize).any(|tick| {
        let at = scene.at_tick(tick);
        s.obstacles.iter().enumerate().any(|(i, o)| {
            o.motion.is_some()
                && (0..at.len()).any(|j| j != i && footprint_gap(&at[i], &at[j]) < room)
        })
    })
}

/// A formation: per robot its leader and its offset from it, in the
/// master's body frame (x forward, y left).
struct Tree {
    leader: Vec<Option<usize>>,
    offset: Vec<[f64; 2]>,
}

impl Tree {
    /// Body-frame position of every robot relative to the master.
    fn positions(&self) -> Vec<[f64; 2]> {
        (0..self.leader.len())
            .map(|i| {
                let (mut p, mut a) = ([0.0, 0.0], i);
                while let Some(l) = self.leader[a] {
                    p = [p[0] + self.offset[a][0], p[1] + self.offset[a][1]];
                    a = l;
                }
                p
            })
            .collect()
    }
}

fn formation(shape: Shape, n: usize, s: f64) -> Tree {
    let mut leader = vec![None; n];
    let mut offset = vec![[0.0, 0.0]; n];
    match shape {
        // Alternating left and right of the master; each follows its
        // neighbour nearer the master.
        Shape::Abreast => {
            for i in 1..n {
                let side = if i % 2 == 1 { 1.0 } else { -1.0 };
                leader[i] = Some(i.saturating_sub(2));
                offset[i] = [0.0, side * s];
            }
        }
        // Two arms back from the master at the apex, each a chain.
        Shape::V => {
            let a = s * std::f64::consts::FRAC_1_SQRT_2;
            for i in 1..n {
                let side = if i % 2 == 1 { 1.0 } else { -1.0 };
                leader[i] = Some(i.saturating_sub(2));
                offset[i] = [-a, side * a];
            }
        }
        // Rows of 2, 3, … behind the master, every robot its follower.
        Shape::Wedge => {
            let (mut row, mut k) = (1, 0);
            for i in 1..n {
                if k > row {
                    row += 1;
                    k = 0;
                }
                let y = (k as f64 - row as f64 / 2.0) * s;
                leader[i] = Some(0);
                offset[i] = [-(row as f64) * s, y];
                k += 1;
            }
        }
        // A chain: each follows the one ahead of it.
        Shape::Column => {
            for i in 1..n {
                leader[i] = Some(i - 1);
                offset[i] = [-s, 0.0];
            }
        }
        // Single file, each placed directly behind the master.
        Shape::Queue => {
            for i in 1..n {
                leader[i] = Some(0);
                offset[i] = [-(i as f64) * s, 0.0];
            }
        }
    }
    Tree { leader, offset }
}

fn pair(p: [f64; 2]) -> String {
    format!("[{:.3}, {:.3}]", p[0], p[1])
}

/// Rotate a body-frame vector into the world by `heading`.
fn world(heading: f64, b: [f64; 2]) -> [f64; 2] {
    let (sn, c) = heading.sin_cos();
    [c * b[0] - sn * b[1], sn * b[0] + c * b[1]]
}

/// An obstacle table (`[[obstacles]]` body) centred at `at`.
fn obstacle(rng: &mut Rng, at: [f64; 2]) -> String {
    match rng.below(3) {
        0 => format!(
            "circle = {{ center_m = {}, radius_m = {:.3} }}\n",
            pair(at),
            rng.uniform(0.12, 0.35)
        ),
        1 => format!(
            "box = {{ center_m = {}, size_m = {}, rotation_rad = {:.3} }}\n",
            pair(at),
            pair([rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6)]),
            rng.uniform(-PI, PI)
        ),
        _ => {
            // An L or a U, unit-sized, scaled, rotated and centred on `at`.
            let l: &[[f64; 2]] = &[
                [-0.5, -0.5],
                [0.5, -0.5],
                [0.5, -0.1],
                [-0.1, -0.1],
                [-0.1, 0.5],
                [-0.5, 0.5],
            ];
            let u: &[[f64; 2]] = &[
                [-0.5, -0.5],
                [0.5, -0.5],
                [0.5, 0.5],
                [0.2, 0.5],
                [0.2, -0.2],
                [-0.2, -0.2],
                [-0.2, 0.5],
                [-0.5, 0.5],
            ];
            let shape = if rng.chance(0.5) { l } else { u };
            let size = rng.uniform(0.35, 0.8);
            let turn = rng.uniform(-PI, PI);
            let vertices: Vec<String> = shape
                .iter()
                .map(|v| {
                    let w = world(turn, [v[0] * size, v[1] * size]);
                    pair([at[0] + w[0], at[1] + w[1]])
                })
                .collect();
            format!("polygon_m = [{}]\n", vertices.join(", "))
        }
    }
}

/// Draw `draw` of `seed`: the shape and the scenario text.
fn draw_text(seed: u64, draw: u64) -> (Shape, String) {
    let mut rng = Rng::stream(seed, draw);
    let shape = Shape::ALL[rng.below(Shape::ALL.len())];
    let n = 3 + rng.below(5);
    let spacing = rng.uniform(0.7, 1.0);
    let radius = if rng.chance(0.5) { 0.16 } else { 0.212 };
    let heading = rng.uniform(-PI, PI);
    let distance = rng.uniform(7.0, 10.0);
    let start = [rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0)];
    let forward = world(heading, [1.0, 0.0]);
    let goal = [
        start[0] + distance * forward[0],
        start[1] + distance * forward[1],
    ];
    let kinds = match rng.below(3) {
        0 => "ugv",
        1 => "uav",
        _ => "mixed",
    };
    let master_speed = rng.uniform(0.2, 0.3);
    let tree = formation(shape, n, spacing);
    let positions = tree.positions();

    let mut t = String::new();
    let _ = writeln!(t, "# generated: seed {seed}, draw {draw}");
    let _ = writeln!(t, "name = \"generated-{seed}\"");
    let _ = writeln!(
        t,
        "description = \"{} of {n} ({kinds}), goal {distance:.1} m away\"",
        shape.name()
    );
    let _ = writeln!(t, "dt_s = 0.01");
    // Half as long again as the straight drive at full speed, plus 30 s:
    // room for detours, waiting for a moving obstacle and the slow final
    // approach (the reference gain slows the master near the goal).
    let _ = writeln!(
        t,
        "duration_s = {:.0}",
        1.5 * distance / master_speed + 30.0
    );
    let _ = writeln!(t, "clock = \"lockstep\"");
    let _ = writeln!(t, "seed = {seed}");
    let edges: Vec<String> = (0..n)
        .filter_map(|i| tree.leader[i].map(|l| format!("[{l}, {i}]")))
        .collect();
    let _ = writeln!(t, "edges = [{}]", edges.join(", "));
    for (i, position) in positions.iter().enumerate() {
        let kind = match kinds {
            "mixed" if rng.chance(0.5) => "uav",
            "mixed" => "ugv",
            k => k,
        };
        let p = world(heading, *position);
        let _ = writeln!(t, "\n[[agents]]\nid = {i}\nkind = \"{kind}\"");
        let _ = writeln!(t, "start_m = {}", pair([start[0] + p[0], start[1] + p[1]]));
        let _ = writeln!(t, "start_yaw_rad = {heading:.4}");
        let _ = writeln!(t, "radius_m = {radius}");
        if i == 0 {
            let _ = writeln!(t, "max_speed_mps = {master_speed:.3}");
        } else {
            let _ = writeln!(t, "max_speed_mps = 0.6");
            let _ = writeln!(t, "offset_m = {}", pair(world(heading, tree.offset[i])));
        }
    }
    let _ = writeln!(t, "\n[yaw]\nstop_to_turn = false");
    let _ = writeln!(t, "\n[goal]\nposition_m = {}", pair(goal));
    if seed % 2 == 1 {
        let _ = writeln!(t, "\n[sensing]\nfov = \"disc\"");
    }
    // On or near the course: between 2.5 m from the start and 2 m before
    // the goal, within 0.8 m of the line.
    let on_course = |rng: &mut Rng| {
        let along = rng.uniform(2.5, distance - 2.0);
        let across = rng.uniform(-0.8, 0.8);
        let w = world(heading, [along, across]);
        [start[0] + w[0], start[1] + w[1]]
    };
    let count = 1 + rng.below(3);
    let gap = count >= 2 && rng.chance(0.3);
    let moving = rng.chance(0.25);
    let mut bodies: Vec<String> = Vec::new();
    if gap {
        // Two circles facing each other across the course: a pass, a
        // squeeze or single file.
        let along = rng.uniform(3.0, distance - 3.0);
        let width = rng.uniform(0.8, 1.8);
        let off = rng.uniform(-0.3, 0.3);
        for side in [-1.0, 1.0] {
            let w = world(heading, [along, off + side * (width / 2.0 + 0.25)]);
            bodies.push(format!(
                "circle = {{ center_m = {}, radius_m = 0.25 }}\n",
                pair([start[0] + w[0], start[1] + w[1]])
            ));
        }
    }
    while bodies.len() < count {
        if moving && bodies.len() == count - 1 {
            // Walks back and forth across the course.
            let along = rng.uniform(3.0, distance - 2.5);
            let side = if rng.chance(0.5) { 1.0 } else { -1.0 };
            let from = world(heading, [along, side * rng.uniform(1.8, 2.5)]);
            let across = world(heading, [0.0, -side * rng.uniform(3.0, 4.5)]);
            let mut body = obstacle(&mut rng, [start[0] + from[0], start[1] + from[1]]);
            let _ = writeln!(
                body,
                "motion = {{ waypoints_m = [{}], speed_mps = {:.3}, repeat = true }}",
                pair(across),
                rng.uniform(0.05, 0.15)
            );
            bodies.push(body);
        } else {
            let at = on_course(&mut rng);
            bodies.push(obstacle(&mut rng, at));
        }
    }
    for body in bodies {
        let _ = write!(t, "\n[[obstacles]]\n{body}");
    }
    (shape, t)
}

/// One generated scenario flown in memory.
#[derive(Debug, Clone)]
pub struct Flown {
    pub seed: u64,
    pub shape: Shape,
    pub sector: bool,
    pub moving: bool,
    pub tally: crate::inprocess::Tally,
}

impl Flown {
    /// What went wrong, one word per failure class (empty: clean).
    pub fn failures(&self) -> Vec<&'static str> {
        let t = &self.tally;
        let mut why = Vec::new();
        if t.contacts > 0 {
            why.push("contact");
        }
        if t.overlaps > 0 {
            why.push("overlap");
        }
        if !t.goal_reached {
            why.push("goal not reached");
        }
        why
    }

    /// One line: seed, shape, camera, what went wrong.
    pub fn describe(&self) -> String {
        let t = &self.tally;
        format!(
            "seed {} ({}, {}{}): {} contact ticks, {} overlap ticks, min clearance {}, min separation {}, goal {}",
            self.seed,
            self.shape.name(),
            if self.sector { "sector" } else { "disc" },
            if self.moving { ", moving obstacle" } else { "" },
            t.contacts,
            t.overlaps,
            t.min_clearance_m
                .map_or("—".into(), |c| format!("{c:.3} m")),
            t.min_separation_m
                .map_or("—".into(), |c| format!("{c:.3} m")),
            if t.goal_reached {
                "reached"
            } else {
                "not reached"
            }
        )
    }
}

/// Generate and fly the scenarios of `seeds`; also returns how many draws
/// the loader refused along the way.
pub fn fly_suite(seeds: std::ops::Range<u64>) -> anyhow::Result<(Vec<Flown>, u32)> {
    let mut flown = Vec::with_capacity(seeds.end.saturating_sub(seeds.start) as usize);
    let mut rejected = 0;
    for seed in seeds {
        let g = generate(seed).map_err(anyhow::Error::msg)?;
        rejected += g.rejected;
        let tally = crate::inprocess::fly_tally(&g.scenario)?;
        flown.push(Flown {
            seed,
            shape: g.shape,
            sector: matches!(
                g.scenario.sensing.fov,
                protocol::obstacles::Fov::Sector { .. }
            ),
            moving: g.scenario.obstacles.iter().any(|o| !o.is_static()),
            tally,
        });
    }
    Ok((flown, rejected))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_scenario() {
        let a = generate(11).unwrap();
        let b = generate(11).unwrap();
        assert_eq!(a.text, b.text);
        assert_ne!(a.text, generate(12).unwrap().text);
    }

    #[test]
    fn generated_scenarios_cover_what_they_promise() {
        let mut shapes = std::collections::BTreeSet::new();
        let (mut sector, mut disc, mut moving, mut polygons, mut uav, mut ugv) = (0, 0, 0, 0, 0, 0);
        for seed in 0..60 {
            let g = generate(seed).unwrap();
            let s = &g.scenario;
            shapes.insert(g.shape.name());
            assert!((3..=7).contains(&s.n_agents()), "{}", g.text);
            assert!((1..=3).contains(&s.obstacles.len()), "{}", g.text);
            let protocol::scenario::Route::Goal { position_m, .. } = s.route else {
                panic!("a goal route");
            };
            let start = s.agents[s.master].start_m;
            let d = (position_m[0] - start[0]).hypot(position_m[1] - start[1]);
            assert!((7.0..=10.0).contains(&d), "goal {d} m away");
            match s.sensing.fov {
                protocol::obstacles::Fov::Sector { .. } => sector += 1,
                protocol::obstacles::Fov::Disc { .. } => disc += 1,
            }
            moving += s.obstacles.iter().filter(|o| !o.is_static()).count();
            polygons += s
                .obstacles
                .iter()
                .filter(|o| matches!(o.shape, protocol::obstacles::Shape::Polygon { .. }))
                .count();
            for a in &s.agents {
                match a.kind {
                    protocol::scenario::Kind::Uav => uav += 1,
                    protocol::scenario::Kind::Ugv => ugv += 1,
                }
            }
        }
        assert_eq!(shapes.len(), Shape::ALL.len(), "{shapes:?}");
        assert_eq!((sector, disc), (30, 30));
        assert!(moving > 0 && polygons > 0 && uav > 0 && ugv > 0);
    }

    #[test]
    fn every_formation_keeps_its_robots_apart() {
        for shape in Shape::ALL {
            for n in 3..=7 {
                let p = formation(shape, n, 0.7).positions();
                for i in 0..n {
                    for j in i + 1..n {
                        let d = (p[i][0] - p[j][0]).hypot(p[i][1] - p[j][1]);
                        assert!(d > 0.45, "{} of {n}: {i} and {j} {d} m apart", shape.name());
                    }
                }
            }
        }
    }

    /// The property the safety layer must give: on every generated
    /// scenario, no contact, no overlap, and the goal reached. (Before the
    /// safety filter, 25 of these 50 and 372 of 1000 were clean.)
    #[test]
    fn generated_scenarios_fly_without_contact_or_overlap_and_reach_the_goal() {
        let (flown, _) = fly_suite(0..CI_SCENARIOS).unwrap();
        let failed: Vec<String> = flown
            .iter()
            .filter(|f| !f.tally.clean())
            .map(Flown::describe)
            .collect();
        assert!(
            failed.is_empty(),
            "{} of {CI_SCENARIOS} generated scenarios failed:\n{}",
            failed.len(),
            failed.join("\n")
        );
    }

    /// Seeds of the long mode that once failed, each for its own reason,
    /// flown on every `cargo test` so that none comes back: 9100 (the
    /// master crawled round a circle at 2 cm/s), 7046 (the master stepped
    /// round one obstacle and back for 60 s), 1053 (a slave caught by a
    /// repeating walk turning back), 7062 (a master wedged between a
    /// moving obstacle and its slaves stood still and was run over), 7010
    /// (a moving S-shaped polygon on its second pass), 10097 (a master
    /// shaking in the nook between two circles), 10172 (a master pushed
    /// past its goal by its own slaves closing up).
    #[test]
    fn seeds_that_once_failed_stay_clean() {
        let failed: Vec<String> = [9100, 7046, 1053, 7062, 7010, 10097, 10172]
            .into_iter()
            .flat_map(|seed| fly_suite(seed..seed + 1).unwrap().0)
            .filter(|f| !f.tally.clean())
            .map(|f| f.describe())
            .collect();
        assert!(failed.is_empty(), "failed again:\n{}", failed.join("\n"));
    }

    /// Scenarios of the independent generator (`tools/independent-scenarios.py`)
    /// that once failed: 28 (a sliding master turned into a slave pulling
    /// away from it, −1 mm, when each banked on the other's velocity), 149
    /// (a master near its goal fled its own slaves and never got there) and
    /// 251 (a 0.2 m/s master whose escape attempts, 10 s and then 20 s,
    /// each gave up 1–2 m short of coming round a wall of three obstacles).
    #[test]
    fn independent_scenarios_that_once_failed_stay_clean() {
        for (name, text) in [
            (
                "s28",
                include_str!("../../tools/independent-regression/s28.toml"),
            ),
            (
                "s149",
                include_str!("../../tools/independent-regression/s149.toml"),
            ),
            (
                "s251",
                include_str!("../../tools/independent-regression/s251.toml"),
            ),
        ] {
            let s = Scenario::parse(name, text).unwrap();
            let t = crate::inprocess::fly_tally(&s).unwrap();
            assert!(t.clean(), "{name} failed again: {t:?}");
        }
    }

    /// A scenario with one circle and one box at `box_x`, walking
    /// `walk_y` metres across (no walk for 0).
    fn two_obstacles(box_x: f64, walk_y: f64) -> Scenario {
        let motion = if walk_y == 0.0 {
            String::new()
        } else {
            format!("motion = {{ waypoints_m = [[0.0, {walk_y}]], speed_mps = 0.1 }}")
        };
        let text = format!(
            r#"
name = "walk"
dt_s = 0.01
duration_s = 10
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
[goal]
position_m = [1.0, 0.0]
[[obstacles]]
circle = {{ center_m = [5.0, 2.0], radius_m = 0.3 }}
[[obstacles]]
box = {{ center_m = [{box_x}, -2.0], size_m = [0.4, 0.4] }}
{motion}
"#
        );
        crate::validate::parse("walk.toml", &text).unwrap()
    }

    #[test]
    fn a_walk_through_another_obstacle_is_refused_and_one_clear_of_it_is_not() {
        // Straight up through the circle's centre.
        assert!(walks_into_another(&two_obstacles(5.0, 4.0)));
        // Up a line 1.5 m to the side: room for a robot between them.
        assert!(!walks_into_another(&two_obstacles(6.5, 4.0)));
        // Standing still where the walk would have gone: no walk, no refusal.
        assert!(!walks_into_another(&two_obstacles(5.0, 0.0)));
    }

    /// Scenarios the property test flies on every `cargo test`.
    const CI_SCENARIOS: u64 = 50;
}
