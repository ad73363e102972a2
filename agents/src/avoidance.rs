//! Obstacle avoidance (the paper's section VIII), generalised to N slaves in a
//! leader–follower tree: pure geometry, no IPC, no clock.
//!
//! Data flow, once per tick: the detector hands every robot the obstacle
//! virtual circles it sees ([`ObstacleView`], relative to the robot, world
//! axes). The master asks its [`MasterPlanner`] and heads for
//! [`MasterPlan::via`] instead of its waypoint while an obstacle is in the
//! way; it broadcasts the mode (and, in `Squeeze`, the corridor). Every slave
//! asks its [`SlavePlanner`] with its leader's broadcast and holds
//! [`SlavePlan::offset`] from its leader. The controller smooths offset
//! changes. The planners remember only the event under way (which obstacle,
//! which side), so that a decision once taken holds while the estimate it
//! was taken on wobbles; [`plan_master`] and [`plan_slave`] are one tick of
//! a fresh planner.
//!
//! # Frames
//! Everything is decided in a *course frame*: x along the unit course, y to
//! its left. [`FormationLayout`] holds the whole nominal formation in the
//! master's course frame (origin at the master); a slave places its row, its
//! leader and the obstacles it sees in that frame. Obstacles are located by
//! what the slave measures *relative to its leader* (`center − leader_rel`),
//! anchored at the leader's nominal layout position, so the offsets returned
//! are relative to where the leader actually is. Anchoring at the slave's own
//! nominal position instead would feed the slave's avoidance motion back into
//! the obstacle estimate: it would settle half way between its slot and the
//! safe point. Build the layout along the master's course.
//!
//! # Decisions
//! - Threat ([`threatens`]): ahead or alongside (`−(R + r) < t < lookahead`)
//!   and laterally closer than `R + r + margin/2`, while every construction
//!   keeps `margin`: the half margin is hysteresis, so a robot that reached its
//!   safe point is not re-threatened by the point itself. An event under way
//!   lasts while its obstacle is within a full margin laterally and one robot
//!   radius longer behind (the release window): a box seen partly, then
//!   whole, moves its virtual circle by centimetres, and must not end and
//!   restart the event.
//! - Master, one obstacle (strategy 2, [`Mode::AvoidMaster`]): the paper's
//!   point `O + (R + r + margin)·n` when the straight segment to it stays
//!   outside the inflated circle `R + r`; otherwise the tangent point of the
//!   circle `R + r + margin` on the same side, pushed further along the tangent
//!   (every point of a tangent line lies outside the circle). Inside that
//!   circle: straight away from the centre, leaning to the chosen side.
//!   Alongside, outside it: on along the course at the clearance. The side
//!   `n` is away from the centre when the event begins and is kept (see
//!   [`MasterPlanner`]).
//! - Master, two facing obstacles: `Pass`, `Squeeze` or `Queue` by the
//!   passage width across the course ([`gap_mode`]); the via is C, the
//!   midpoint of A and B (where the segment O1–O2 meets the circles; for equal
//!   radii the paper's midpoint of O1–O2). Its lateral coordinate is the
//!   centre of the passage, which is C's for a pair abreast of each other; in
//!   `Pass` it is shifted so that the formation's band, not the master, is
//!   centred (C itself for a symmetric formation). Once the master is within
//!   one spacing of C the via runs on along the course. A pair too narrow
//!   even for one robot is treated as the detector's grouped circle (the
//!   smallest circle enclosing both) and avoided by strategy 2. The master
//!   keeps the pair's mode until the pair is behind the formation's tail (its
//!   depth, or the queue's length, plus one robot radius for followers
//!   lagging their slots). A passable pair does not take over a strategy-2
//!   event round one of its members.
//! - Slaves: `Queue`, then `Squeeze` inherited from the leader; then, to
//!   stay squeezed or queued, a facing pair the slave sees itself (which
//!   keeps a tail in single file after a master with a short-range camera
//!   has lost sight of the gap); then strategy 1 ([`Mode::AvoidSlave`]): the
//!   row opens up round the obstacle, each member packing away from its
//!   centre line ([`pack_row`] per side), the other way only if that way
//!   crosses the master's course line or runs into another obstacle; members
//!   on the side the master steps to move out with it. Otherwise the nominal
//!   offset. See [`SlavePlanner`].
//!
//! Limitations: one event at a time (the nearest obstacle or pair); the
//! master's strategy 2 assumes it leads its row (slaves sharing the master's
//! row treat it as immovable); rows closer than `2r` longitudinally may
//! touch when squeezed; a slave of a slave does not see the master's step
//! aside; a restarted agent starts without the event under way.

use glam::DVec2;
use protocol::wire::Mode;

/// Tolerance on the fit rules, so a gap exactly at a threshold is decided by
/// the rule and not by rounding.
const FIT_TOL_M: f64 = 1e-9;

/// An obstacle circle as one robot sees it: centre relative to the robot's
/// centre, WORLD axes (already rotated out of the robot frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleView {
    pub center: DVec2,
    pub radius_m: f64,
}

/// Sizes every construction uses. Negative or non-finite values are read as
/// zero, and `spacing_m` is raised to at least `2·robot_radius_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidParams {
    /// `r`: every robot's virtual circle.
    pub robot_radius_m: f64,
    /// Clearance added to every construction; the threat test uses half of
    /// it (hysteresis).
    pub margin_m: f64,
    /// Obstacles farther ahead than this are ignored (camera range).
    pub lookahead_m: f64,
    /// Centre-to-centre spacing in a queue or a squeezed row (≥ 2r + margin).
    pub spacing_m: f64,
}

impl Default for AvoidParams {
    /// The paper's sizes: 0.32 m robot circles, 2.2 m camera range.
    fn default() -> Self {
        Self {
            robot_radius_m: 0.32,
            margin_m: 0.05,
            lookahead_m: 2.2,
            spacing_m: 0.69,
        }
    }
}

impl AvoidParams {
    fn sanitized(&self) -> Self {
        let r = non_negative(self.robot_radius_m);
        Self {
            robot_radius_m: r,
            margin_m: non_negative(self.margin_m),
            // +∞ is a valid "no range limit".
            lookahead_m: if self.lookahead_m > 0.0 {
                self.lookahead_m
            } else {
                0.0
            },
            spacing_m: non_negative(self.spacing_m).max(2.0 * r),
        }
    }
}

fn non_negative(v: f64) -> f64 {
    if v.is_finite() && v > 0.0 { v } else { 0.0 }
}

/// The unit vector of `v`, if it has a direction.
fn unit(v: DVec2) -> Option<DVec2> {
    v.try_normalize()
}

/// A course frame: x along the course, y to its left.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    along: DVec2,
}

impl Frame {
    fn new(course: DVec2) -> Option<Self> {
        unit(course).map(|along| Self { along })
    }

    fn left(self) -> DVec2 {
        self.along.perp()
    }

    fn to_local(self, v: DVec2) -> DVec2 {
        DVec2::new(v.dot(self.along), v.dot(self.left()))
    }

    fn to_world(self, q: DVec2) -> DVec2 {
        self.along * q.x + self.left() * q.y
    }
}

/// The obstacle's centre and radius, or `None` for a sample no construction
/// can use (non-finite); a negative radius reads as a point.
fn usable(o: &ObstacleView) -> Option<(DVec2, f64)> {
    (o.center.is_finite() && o.radius_m.is_finite()).then(|| (o.center, o.radius_m.max(0.0)))
}

/// The threat window for a circle at course-frame position `q` (relative to
/// the robot): `rear_extra_m` lengthens how long it counts once alongside.
fn in_window(q: DVec2, radius: f64, p: &AvoidParams, horizon: f64, rear_extra_m: f64) -> bool {
    window(q, radius, p, horizon, rear_extra_m, p.margin_m / 2.0)
}

/// The window an event already under way is kept in: a full margin
/// laterally instead of half of it, so that an estimate wobbling about the
/// entry threshold (a box seen partly, then whole) cannot end the event and
/// start it again every other tick.
fn in_release_window(
    q: DVec2,
    radius: f64,
    p: &AvoidParams,
    horizon: f64,
    rear_extra_m: f64,
) -> bool {
    window(q, radius, p, horizon, rear_extra_m, p.margin_m)
}

fn window(
    q: DVec2,
    radius: f64,
    p: &AvoidParams,
    horizon: f64,
    rear_extra_m: f64,
    lateral_margin_m: f64,
) -> bool {
    let r = p.robot_radius_m;
    q.x > -(radius + r) - rear_extra_m && q.x < horizon && q.y.abs() < radius + r + lateral_margin_m
}

/// Whether an obstacle threatens a robot moving along `course`: ahead or
/// alongside (`−(R + r) < t < lookahead`, `t = O·course`) and laterally
/// closer than `R + r + margin/2`. A zero course threatens nothing.
///
/// ```
/// use formica_agents::avoidance::{threatens, AvoidParams, ObstacleView};
/// use glam::DVec2;
/// let p = AvoidParams::default();
/// let ahead = ObstacleView { center: DVec2::new(1.0, 0.5), radius_m: 0.35 };
/// assert!(threatens(&p, DVec2::X, &ahead));
/// let aside = ObstacleView { center: DVec2::new(1.0, 0.7), radius_m: 0.35 };
/// assert!(!threatens(&p, DVec2::X, &aside)); // 0.7 ≥ 0.35 + 0.32 + 0.025
/// ```
pub fn threatens(p: &AvoidParams, course: DVec2, obstacle: &ObstacleView) -> bool {
    let p = p.sanitized();
    match (Frame::new(course), usable(obstacle)) {
        (Some(frame), Some((center, radius))) => {
            in_window(frame.to_local(center), radius, &p, p.lookahead_m, 0.0)
        }
        _ => false,
    }
}

/// The nominal formation laid out along the course: for every agent id,
/// (longitudinal, lateral) coordinates relative to the master, in the course
/// frame (x along `course`, y to its left).
///
/// The master is the agent whose nominal position relative to the master is
/// (closest to) zero, the lowest id on a tie.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationLayout {
    frame: Frame,
    coords: Vec<DVec2>,
    master: usize,
    ranks: Vec<usize>,
}

impl FormationLayout {
    /// `nominal_rel_master[i]`: agent i's nominal position relative to the
    /// master, world axes. A zero course falls back to world +x; a
    /// non-finite position reads as the master's.
    pub fn new(nominal_rel_master: &[DVec2], course: DVec2) -> Self {
        let frame = Frame::new(course).unwrap_or(Frame { along: DVec2::X });
        let coords: Vec<DVec2> = nominal_rel_master
            .iter()
            .map(|&v| {
                if v.is_finite() {
                    frame.to_local(v)
                } else {
                    DVec2::ZERO
                }
            })
            .collect();
        let master = (0..coords.len())
            .min_by(|&a, &b| {
                coords[a]
                    .length_squared()
                    .total_cmp(&coords[b].length_squared())
                    .then(a.cmp(&b))
            })
            .unwrap_or(0);
        // Queue order: the master, then front first. Longitudinal coordinates
        // are compared at micrometre resolution so that agents nominally
        // abreast stay tied (and are ordered by lateral, then id) instead of
        // being ordered by the rounding of the rotation into the frame.
        let station = |i: usize| (coords[i].x * 1e6).round();
        let mut order: Vec<usize> = (0..coords.len()).filter(|&i| i != master).collect();
        order.sort_by(|&a, &b| {
            station(b)
                .total_cmp(&station(a))
                .then(coords[a].y.total_cmp(&coords[b].y))
                .then(a.cmp(&b))
        });
        let mut ranks = vec![0; coords.len()];
        for (rank, &id) in order.iter().enumerate() {
            ranks[id] = rank + 1;
        }
        Self {
            frame,
            coords,
            master,
            ranks,
        }
    }

    /// Number of agents.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// The master's id.
    pub fn master(&self) -> usize {
        self.master
    }

    /// The unit course the layout was built along (world axes).
    pub fn course(&self) -> DVec2 {
        self.frame.along
    }

    /// Agent `id`'s (longitudinal, lateral) coordinates relative to the master.
    pub fn coords(&self, id: usize) -> Option<DVec2> {
        self.coords.get(id).copied()
    }

    /// Rows, front first: walking the agents front to back, a row takes every
    /// agent less than `robot_radius_m` behind its front member (so any two
    /// members of a row differ by less than r longitudinally).
    pub fn rows(&self, robot_radius_m: f64) -> Vec<Vec<usize>> {
        let r = non_negative(robot_radius_m);
        let mut ids: Vec<usize> = (0..self.coords.len()).collect();
        ids.sort_by(|&a, &b| {
            self.coords[b]
                .x
                .total_cmp(&self.coords[a].x)
                .then(self.coords[a].y.total_cmp(&self.coords[b].y))
                .then(a.cmp(&b))
        });
        let mut rows: Vec<Vec<usize>> = Vec::new();
        let mut front = f64::INFINITY;
        for id in ids {
            let x = self.coords[id].x;
            match rows.last_mut() {
                Some(row) if front - x < r => row.push(id),
                _ => {
                    front = x;
                    rows.push(vec![id]);
                }
            }
        }
        rows
    }

    /// The row holding `id` (see [`rows`](Self::rows)).
    pub fn row_of(&self, id: usize, robot_radius_m: f64) -> Option<Vec<usize>> {
        self.rows(robot_radius_m)
            .into_iter()
            .find(|row| row.contains(&id))
    }

    /// Rows: agents whose longitudinal coordinates differ by < robot radius
    /// form one row (side by side). The longest row's length; 0 if empty.
    pub fn max_row_len(&self, robot_radius_m: f64) -> usize {
        self.rows(robot_radius_m)
            .iter()
            .map(Vec::len)
            .max()
            .unwrap_or(0)
    }

    /// Lateral extent (min, max) of all circles (includes ±r); (0, 0) if empty.
    pub fn lateral_extent(&self, robot_radius_m: f64) -> (f64, f64) {
        let r = non_negative(robot_radius_m);
        if self.coords.is_empty() {
            return (0.0, 0.0);
        }
        let lo = self
            .coords
            .iter()
            .map(|q| q.y)
            .fold(f64::INFINITY, f64::min);
        let hi = self
            .coords
            .iter()
            .map(|q| q.y)
            .fold(f64::NEG_INFINITY, f64::max);
        (lo - r, hi + r)
    }

    /// How far the formation reaches behind the master (≥ 0).
    fn depth_m(&self) -> f64 {
        self.coords.iter().map(|q| -q.x).fold(0.0, f64::max)
    }

    /// Single-file order: 0 for the master, then by longitudinal coordinate
    /// descending (front first, compared to the micrometre), ties by lateral
    /// ascending (right first), then id. An unknown id ranks last (`len()`).
    pub fn queue_rank(&self, id: usize) -> usize {
        self.ranks.get(id).copied().unwrap_or(self.ranks.len())
    }
}

/// What a master decides this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MasterPlan {
    /// Formation (clear), AvoidMaster, Pass, Squeeze or Queue.
    pub mode: Mode,
    /// Where the master should head instead of its waypoint, relative to the
    /// master, world axes (None = head for the waypoint).
    pub via: Option<DVec2>,
    /// Squeeze: half-width of the corridor (about the master's course line
    /// through the gap centre) the slaves must fit in; 0 otherwise.
    pub corridor_half_width_m: f64,
}

/// Which passage a gap of `width_m` (measured across the course, see below)
/// allows this formation, with `r`, `m`, `s` the robot radius, margin and
/// spacing:
/// - `Pass`: the whole lateral extent fits, `(hi − lo) + 2m ≤ width`, where
///   `(lo, hi)` is [`FormationLayout::lateral_extent`];
/// - `Squeeze`: every row fits side by side at spacing `s` inside
///   `±b`, `b = width/2 − m − r`: `(n − 1)·s ≤ 2b` for a row of n, which is
///   the brief's `n·s ≤ width − 2m + (s − 2r)`; for the master's own row, whose
///   master stays on the course line, `max(n_left, n_right)·s ≤ b`;
/// - `Queue`: one robot fits, `2r + 2m ≤ width`;
/// - `None`: not even one robot fits (the pair is one obstacle).
///
/// The width is the lateral gap `(lat_left − R_left) − (lat_right + R_right)`.
/// For a pair whose centres are abreast (the paper's case) it equals the gap
/// `|O1O2| − R1 − R2`; for a staggered pair it is smaller, and it is the width
/// a formation moving along the course actually has.
pub fn gap_mode(p: &AvoidParams, layout: &FormationLayout, width_m: f64) -> Option<Mode> {
    let p = p.sanitized();
    if width_m.is_nan() {
        return None;
    }
    let (r, m) = (p.robot_radius_m, p.margin_m);
    let (lo, hi) = layout.lateral_extent(r);
    if (hi - lo) + 2.0 * m <= width_m + FIT_TOL_M {
        Some(Mode::Pass)
    } else if squeeze_fits(&p, layout, width_m) {
        Some(Mode::Squeeze)
    } else if 2.0 * r + 2.0 * m <= width_m + FIT_TOL_M {
        Some(Mode::Queue)
    } else {
        None
    }
}

fn squeeze_fits(p: &AvoidParams, layout: &FormationLayout, width_m: f64) -> bool {
    let b = width_m / 2.0 - p.margin_m - p.robot_radius_m;
    if b < -FIT_TOL_M {
        return false;
    }
    let s = p.spacing_m;
    layout.rows(p.robot_radius_m).iter().all(|row| {
        if row.contains(&layout.master) {
            let ym = layout.coords[layout.master].y;
            let side = |left: bool| {
                row.iter()
                    .filter(|&&j| j != layout.master && (layout.coords[j].y >= ym) == left)
                    .count() as f64
            };
            side(true).max(side(false)) * s <= b + FIT_TOL_M
        } else {
            (row.len().saturating_sub(1)) as f64 * s <= 2.0 * b + FIT_TOL_M
        }
    })
}

/// An obstacle in a course frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    q: DVec2,
    radius: f64,
}

/// A facing pair chosen for passage, in the course frame of the query.
#[derive(Debug, Clone, Copy)]
struct PairPlan {
    mode: Mode,
    via: DVec2,
    half_width: f64,
    /// Nearest point of either circle along the course.
    front: f64,
    /// Longitudinal coordinate of C.
    station: f64,
    members: (usize, usize),
}

#[derive(Debug)]
struct PairQuery<'a> {
    p: &'a AvoidParams,
    seen: &'a [Seen],
    horizon: f64,
    /// Lateral band (lo, hi) the pair must threaten.
    band: (f64, f64),
    /// Lateral coordinate of the master's course line: a facing pair has a
    /// member on either side of it. A slave asks about the formation's gap,
    /// not about one between an obstacle on the master's course and a group
    /// off to the slave's side.
    line_y: f64,
    layout: &'a FormationLayout,
    /// Keep a pair until it is behind the formation's tail (master) or only
    /// behind the robot itself (slave).
    formation_tail: bool,
    /// How far ahead the via stays once the master is at C.
    lead: f64,
    /// Distance to the waypoint: no via beyond it.
    reach: f64,
}

/// Facing pairs: the first passable one along the course, and every pair too
/// narrow to pass (to be avoided as one grouped circle).
fn facing_pairs(query: &PairQuery) -> (Option<PairPlan>, Vec<(usize, usize)>) {
    let p = query.p;
    let (r, m) = (p.robot_radius_m, p.margin_m);
    let seen = query.seen;
    let shadow_hits = |o: &Seen| {
        o.q.y - o.radius - m / 2.0 < query.band.1 && o.q.y + o.radius + m / 2.0 > query.band.0
    };
    let mut best: Option<PairPlan> = None;
    let mut blocked = Vec::new();
    for i in 0..seen.len() {
        for j in i + 1..seen.len() {
            let (a, b) = (seen[i], seen[j]);
            // One each side of the course line; a centre on it counts as left.
            let (left, right) = match (a.q.y >= query.line_y, b.q.y >= query.line_y) {
                (true, false) => (a, b),
                (false, true) => (b, a),
                _ => continue,
            };
            if (a.q.x - b.q.x).abs() >= a.radius + b.radius + 2.0 * r
                || a.q.x >= query.horizon
                || b.q.x >= query.horizon
                || !(shadow_hits(&a) || shadow_hits(&b))
            {
                continue;
            }
            let (e_left, e_right) = (left.q.y - left.radius, right.q.y + right.radius);
            let width = e_left - e_right;
            let behind =
                |tail: f64| a.q.x <= -(a.radius + r) - tail && b.q.x <= -(b.radius + r) - tail;
            let Some(mode) = gap_mode(p, query.layout, width) else {
                if !behind(0.0) {
                    blocked.push((i, j));
                }
                continue;
            };
            let tail = match (query.formation_tail, mode) {
                (false, _) => 0.0,
                (true, Mode::Queue) => p.spacing_m * query.layout.len().saturating_sub(1) as f64,
                (true, _) => query.layout.depth_m(),
            };
            // One robot radius more for followers lagging their slots.
            if behind(tail + r) {
                continue;
            }
            // A, B: where the segment O1–O2 meets the circles; C their midpoint.
            let u = unit(b.q - a.q).unwrap_or(DVec2::Y);
            let c = ((a.q + u * a.radius) + (b.q - u * b.radius)) / 2.0;
            let centre = (e_left + e_right) / 2.0;
            let lateral = match mode {
                // Centre the formation's band, not the master, in the gap.
                Mode::Pass => centre - (query.band.0 + query.band.1) / 2.0,
                _ => centre,
            };
            let plan = PairPlan {
                mode,
                via: DVec2::new(c.x.max(query.lead).min(query.reach), lateral),
                half_width: if mode == Mode::Squeeze {
                    width / 2.0 - m
                } else {
                    0.0
                },
                front: (a.q.x - a.radius).min(b.q.x - b.radius),
                station: c.x,
                members: (i, j),
            };
            if best.is_none_or(|chosen| plan.station < chosen.station) {
                best = Some(plan);
            }
        }
    }
    (best, blocked)
}

/// The smallest circle enclosing two circles (the detector's grouping).
fn enclosing(a: Seen, b: Seen) -> Seen {
    let d = (b.q - a.q).length();
    if d + b.radius <= a.radius {
        return a;
    }
    if d + a.radius <= b.radius {
        return b;
    }
    let radius = (d + a.radius + b.radius) / 2.0;
    let u = unit(b.q - a.q).unwrap_or(DVec2::Y);
    Seen {
        q: a.q + u * (radius - a.radius),
        radius,
    }
}

fn segment_distance(a: DVec2, b: DVec2, point: DVec2) -> f64 {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((point - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - point).length()
}

/// The side strategy 2 steps to when nothing is latched: away from the
/// centre; a centre on the course line sends the master left (+1).
fn away_side(o_lateral: f64) -> f64 {
    if o_lateral > 0.0 { -1.0 } else { 1.0 }
}

/// Strategy 2 in the master's course frame: the via point beside the circle
/// `(o, radius)` on side `side` (+1 left, −1 right); see the module docs.
fn detour(p: &AvoidParams, o: DVec2, radius: f64, reach: f64, side: f64) -> DVec2 {
    let n = if side < 0.0 { DVec2::NEG_Y } else { DVec2::Y };
    let inflated = radius + p.robot_radius_m;
    let rho = inflated + p.margin_m;
    let d = o.length();
    let via = if d > rho && o.x <= 0.0 && n.y * o.y <= 0.0 {
        // Alongside or behind, outside the margin circle, already on side n:
        // run on along the course at the clearance. The paper's point would
        // lie beside or behind the master and turn it round. Both the
        // lateral and the longitudinal distance to O grow along the segment,
        // so it keeps the master's distance d > rho.
        DVec2::new(p.spacing_m, o.y) + n * rho
    } else if d <= rho {
        // Inside the margin circle: away from the centre, leaning to side n
        // (never zero: −o/d·n ≥ 0).
        let away = unit(-o).unwrap_or(n);
        unit(away + n).unwrap_or(n) * rho
    } else {
        let paper = o + n * rho;
        if segment_distance(DVec2::ZERO, paper, o) >= inflated {
            paper
        } else {
            // Tangent from the master to the circle rho, on side n.
            let beta = (rho / d).clamp(-1.0, 1.0).acos();
            let w = -o / d;
            let t1 = o + DVec2::from_angle(beta).rotate(w) * rho;
            let t2 = o + DVec2::from_angle(-beta).rotate(w) * rho;
            let t = if (t1 - o).dot(n) >= (t2 - o).dot(n) {
                t1
            } else {
                t2
            };
            // Carry on along the tangent line past T, so that the via never
            // shrinks to nothing as the master reaches the circle.
            unit(t).map_or(t, |dir| dir * t.length().max(rho))
        }
    };
    // Shortening along the same ray keeps the segment clear.
    if via.x > reach && via.x > 0.0 {
        via * (reach / via.x)
    } else {
        via
    }
}

/// `course`: unit vector from the master toward its waypoint (world axes).
/// `to_waypoint`: vector to the waypoint; obstacles whose centres lie beyond
/// it (along the course) are ignored and no via is planned beyond it.
///
/// One event at a time: the first passable facing pair along the course, or
/// the nearest obstacle threatening the master (whichever starts first);
/// obstacles threatening only slaves leave the master in `Formation`.
///
/// This is one tick without memory, [`MasterPlanner::plan`] on a fresh
/// planner; a controller keeps a [`MasterPlanner`].
pub fn plan_master(
    p: &AvoidParams,
    course: DVec2,
    to_waypoint: DVec2,
    layout: &FormationLayout,
    obstacles: &[ObstacleView],
) -> MasterPlan {
    MasterPlanner::default().plan(p, DVec2::ZERO, course, to_waypoint, layout, obstacles)
}

/// A strategy-2 event under way, in world axes (the course turns as the
/// master steps aside; the obstacle and the side it chose do not).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Detour {
    /// The obstacle's centre and radius as last seen.
    centre: DVec2,
    radius: f64,
    /// The side stepped to, a unit normal.
    side: DVec2,
}

/// The master's avoidance with memory across ticks; pure (positions and
/// obstacles come in, nothing is read from a clock).
///
/// What it remembers is the strategy-2 event: the obstacle (matched by
/// position from tick to tick) and the side the master steps to. The event
/// lasts until the obstacle leaves the release window (a full margin
/// laterally, one robot radius longer behind than the entry window). The
/// side is away from the centre when the event begins and is kept unless the
/// centre shows a full margin over on the side stepped to, where the other
/// side is cheaper by two margins (the first glimpse of a box is the sliver
/// nearest the master, straight ahead); switching back needs the same the
/// other way, a band of two margins. Without memory the centre of a box seen
/// partly and then whole wanders across the course line, and the master
/// would swap sides, or drop the event and take it up again, every other
/// tick. While an event is under way, a passable pair (`Pass`) one of whose
/// members is the obstacle being avoided does not take it over: a group far
/// to the side that only pairs up with that obstacle must not change the
/// mode. Narrower pairs (`Squeeze`, `Queue`, a grouped circle) still do: the
/// second member is close enough to matter.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MasterPlanner {
    detour: Option<Detour>,
}

impl MasterPlanner {
    /// The side of the strategy-2 event under way (a unit normal, world
    /// axes), if any.
    pub fn side(&self) -> Option<DVec2> {
        self.detour.map(|d| d.side)
    }

    /// One tick, as [`plan_master`], for a master at world `position` (only
    /// differences of positions are used: any fixed origin will do).
    pub fn plan(
        &mut self,
        p: &AvoidParams,
        position: DVec2,
        course: DVec2,
        to_waypoint: DVec2,
        layout: &FormationLayout,
        obstacles: &[ObstacleView],
    ) -> MasterPlan {
        let p = p.sanitized();
        let clear = MasterPlan {
            mode: Mode::Formation,
            via: None,
            corridor_half_width_m: 0.0,
        };
        let (Some(frame), true) = (Frame::new(course), position.is_finite()) else {
            self.detour = None;
            return clear;
        };
        let reach = if to_waypoint.is_finite() {
            to_waypoint.length()
        } else {
            f64::INFINITY
        };
        let horizon = p.lookahead_m.min(reach);
        let seen: Vec<Seen> = obstacles
            .iter()
            .filter_map(usable)
            .map(|(center, radius)| Seen {
                q: frame.to_local(center),
                radius,
            })
            .collect();
        // The remembered obstacle, in this tick's frame.
        let latched = self.detour.map(|d| Seen {
            q: frame.to_local(d.centre - position),
            radius: d.radius,
        });
        let (mut pair, blocked) = facing_pairs(&PairQuery {
            p: &p,
            seen: &seen,
            horizon,
            band: layout.lateral_extent(p.robot_radius_m),
            line_y: 0.0,
            layout,
            formation_tail: true,
            lead: p.spacing_m,
            reach,
        });
        if let (Some(pp), Some(l)) = (pair, latched)
            && pp.mode == Mode::Pass
            && [pp.members.0, pp.members.1]
                .iter()
                .any(|&i| same_obstacle(&seen[i], &l))
        {
            pair = None;
        }
        let in_pair = |i: usize| pair.is_some_and(|pp| pp.members.0 == i || pp.members.1 == i);
        let in_blocked = |i: usize| blocked.iter().any(|&(a, b)| a == i || b == i);
        let mut singles: Vec<Seen> = (0..seen.len())
            .filter(|&i| !in_pair(i) && !in_blocked(i))
            .map(|i| seen[i])
            .collect();
        singles.extend(
            blocked
                .iter()
                .filter(|&&(a, b)| !in_pair(a) && !in_pair(b))
                .map(|&(a, b)| enclosing(seen[a], seen[b])),
        );
        let front = |o: &Seen| o.q.x - o.radius;
        let fresh = singles
            .iter()
            .filter(|o| in_window(o.q, o.radius, &p, horizon, 0.0))
            .min_by(|a, b| front(a).total_cmp(&front(b)))
            .copied();
        // The event under way goes on while its obstacle is in the release
        // window, unless another one starts a margin nearer.
        let kept = latched.and_then(|l| {
            singles
                .iter()
                .filter(|o| same_obstacle(o, &l))
                .min_by(|a, b| (a.q - l.q).length().total_cmp(&(b.q - l.q).length()))
                .filter(|o| in_release_window(o.q, o.radius, &p, horizon, p.robot_radius_m))
                .copied()
        });
        let threat = match (kept, fresh) {
            (Some(k), Some(f)) if front(&f) < front(&k) - p.margin_m => Some((f, None)),
            (Some(k), _) => Some((k, self.detour.map(|d| frame.to_local(d.side).y))),
            (None, f) => f.map(|f| (f, None)),
        };
        match (pair, threat) {
            (Some(pp), t) if t.is_none_or(|(t, _)| pp.front <= front(&t)) => {
                self.detour = None;
                MasterPlan {
                    mode: pp.mode,
                    via: Some(frame.to_world(pp.via)),
                    corridor_half_width_m: pp.half_width,
                }
            }
            (_, Some((t, side))) => {
                let side = match side {
                    // The first glimpse of a box is the sliver nearest the
                    // master, straight ahead: once it shows the centre a
                    // margin over on the side stepped to, step the other way.
                    // Switching back needs the centre a margin over on that
                    // side: a band of two margins, no ping-pong.
                    Some(y) if y != 0.0 && y.signum() * t.q.y <= p.margin_m => y.signum(),
                    _ => away_side(t.q.y),
                };
                self.detour = Some(Detour {
                    centre: position + frame.to_world(t.q),
                    radius: t.radius,
                    side: frame.to_world(DVec2::new(0.0, side)),
                });
                MasterPlan {
                    mode: Mode::AvoidMaster,
                    via: Some(frame.to_world(detour(&p, t.q, t.radius, reach, side))),
                    corridor_half_width_m: 0.0,
                }
            }
            _ => {
                self.detour = None;
                clear
            }
        }
    }
}

/// Whether circle `o` is the remembered circle `l` seen again: their centres
/// are closer than the sum of the radii. A box seen partly and then whole
/// moves its virtual centre by less than its own circle's radius, and the
/// formation moves a few millimetres a tick.
fn same_obstacle(o: &Seen, l: &Seen) -> bool {
    (o.q - l.q).length() < o.radius + l.radius
}

/// What a slave decides this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlavePlan {
    pub mode: Mode,
    /// Desired leader→self offset, world axes.
    pub offset: DVec2,
}

/// A slave's view of this tick.
#[derive(Debug, Clone, Copy)]
pub struct SlaveInputs<'a> {
    pub id: usize,
    pub leader_id: usize,
    /// Leader position − own position (world axes).
    pub leader_rel: DVec2,
    /// Unit: the leader's direction of travel (the caller supplies a fallback
    /// when the leader is stopped).
    pub course: DVec2,
    /// This tick's scheduled offset leader→self (world axes).
    pub nominal_offset: DVec2,
    /// Whole nominal formation in the (master's) course frame.
    pub layout: &'a FormationLayout,
    /// Leader's broadcast mode (a slave of a slave inherits Squeeze/Queue).
    pub leader_mode: Mode,
    /// Leader's broadcast value when `leader_mode` is Squeeze.
    pub corridor_half_width_m: f64,
    /// The leader's own step aside (strategy 2) as it broadcasts it, world
    /// axes; `leader_rel` has it subtracted already.
    pub leader_shift: DVec2,
    pub obstacles: &'a [ObstacleView],
}

/// In order of precedence:
/// 1. leader `Queue` → `Queue`, offset `−course·spacing·(rank(id) − rank(leader))`
///    reached in two moves: the slave holds its current lateral offset while
///    it is more than `spacing − 2r` ahead of its station, then merges, so two
///    slaves abreast do not cross paths;
/// 2. leader `Squeeze` → `Squeeze`, this row squeezed into the corridor
///    ([`squeezed_lateral`]); a corridor this row cannot fit in is ignored;
/// 3. while this slave is already squeezed or queued (its mode of the tick
///    before): a facing pair it sees itself, one member either side of the
///    master's course line, that the formation can only pass squeezed or
///    queued → that mode (keeps the tail of a queue in single file once the
///    master has lost sight of the gap; it never starts one, or a far group
///    and an obstacle the slave sees partly would queue it on their own);
/// 4. an obstacle threatening a member of this slave's row (at its slot,
///    kept one robot radius longer behind for followers lagging their slots)
///    → strategy 1, [`SlavePlanner`]: every member of the row packs away
///    from the obstacle's centre line ([`pack_row`] on each side), the other
///    way only if that way is blocked; `AvoidSlave` if this slave or its
///    leader moves;
/// 5. otherwise `Formation`, the nominal offset.
///
/// A zero course returns `Formation` with the nominal offset. This is one
/// tick without memory, [`SlavePlanner::plan`] on a fresh planner; a
/// controller keeps a [`SlavePlanner`].
pub fn plan_slave(p: &AvoidParams, s: &SlaveInputs) -> SlavePlan {
    SlavePlanner::default().plan(p, s)
}

/// A strategy-1 event under way: the obstacle as last seen (in the layout
/// frame anchored at the leader's nominal place) and, for every member of
/// the row, the side it packs to (+1 left, −1 right) and the lateral it was
/// packed to last.
#[derive(Debug, Clone, PartialEq)]
struct RowEvent {
    obstacle: Seen,
    sides: Vec<(usize, f64, f64)>,
}

/// A slave's avoidance with memory across ticks; pure.
///
/// Strategy 1, as decided here:
/// - Sides: a member of the threatened row packs away from the obstacle's
///   centre line (the paper's `u` for a slave outside the obstacle), so no
///   member is moved across the obstacle; a centre exactly on a member's
///   line sends it the way the master steps (left for a centre on the
///   course line). A member packs the other way only if its way is blocked:
///   it would cross the master's course line (the master's path), or run
///   into another obstacle.
/// - The sides are decided once, when the event begins, and kept while the
///   same obstacle (matched by position) threatens the row within the
///   release window (see the module docs). While the event lasts a member
///   only ever moves further away from the obstacle, so that an estimate
///   growing and shrinking as more of a box comes into view cannot move a
///   slave to and fro, or in and out of `AvoidSlave`, at the obstacle's
///   edge. Slaves decide on their own, from what each sees: a rule that
///   depends only on which side of the obstacle each member is keeps them
///   in agreement, where comparing the cost of two packings flips with a few
///   centimetres of estimate.
/// - Master stepping aside (strategy 2, `leader_shift`): slaves hold their
///   lateral positions, but in a threatened row the members on the side the
///   master steps to move out with it, keeping their nominal lateral
///   distance to the master, so that packing never puts one into the
///   master's detour.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlavePlanner {
    row: Option<RowEvent>,
    /// Squeezed or queued the tick before.
    in_pair: bool,
}

impl SlavePlanner {
    /// The side agent `id` packs to in the strategy-1 event under way (+1
    /// left of the course, −1 right), if any.
    pub fn side_of(&self, id: usize) -> Option<f64> {
        self.row
            .as_ref()
            .and_then(|e| e.sides.iter().find(|m| m.0 == id).map(|m| m.1))
    }

    /// One tick, as [`plan_slave`].
    pub fn plan(&mut self, p: &AvoidParams, s: &SlaveInputs) -> SlavePlan {
        let plan = self.decide(p, s);
        self.in_pair = matches!(plan.mode, Mode::Queue | Mode::Squeeze);
        plan
    }

    fn decide(&mut self, p: &AvoidParams, s: &SlaveInputs) -> SlavePlan {
        let p = p.sanitized();
        let formation = SlavePlan {
            mode: Mode::Formation,
            offset: s.nominal_offset,
        };
        let Some(course) = unit(s.course) else {
            self.row = None;
            return formation;
        };
        if !(s.leader_rel.is_finite() && s.nominal_offset.is_finite()) {
            self.row = None;
            return formation;
        }
        // The leader's pair mode first; else a pair this slave sees itself
        // (only to carry on a queue or squeeze already under way).
        let plan = pair_plan(&p, s, course, s.leader_mode, s.corridor_half_width_m).or_else(|| {
            own_pair(&p, s, course)
                .filter(|_| self.in_pair)
                .and_then(|pair| pair_plan(&p, s, course, pair.mode, pair.half_width))
        });
        if let Some(plan) = plan {
            self.row = None;
            return plan;
        }
        if let Some(offset) = strategy1(&p, s, &mut self.row) {
            return SlavePlan {
                mode: Mode::AvoidSlave,
                offset,
            };
        }
        formation
    }
}

/// The queue offset `−course·spacing·(rank(id) − rank(leader))`, reached in
/// two moves: while this slave is still ahead of its station (along the
/// course, relative to its leader) it holds its current lateral offset, and
/// it merges into the file over the last `spacing − 2r`, where it is already
/// at least `2r` behind the station in front. Merging at once makes two
/// slaves abreast cross paths: the one dropping back to the later station
/// cuts through the one merging ahead of it.
/// A slave's plan in a facing-pair mode: single file, or the row scaled into
/// the corridor (`None` when the mode is neither, or the row cannot fit).
fn pair_plan(
    p: &AvoidParams,
    s: &SlaveInputs,
    course: DVec2,
    mode: Mode,
    half_width: f64,
) -> Option<SlavePlan> {
    match mode {
        Mode::Queue => Some(SlavePlan {
            mode,
            offset: queue_offset(p, s, course),
        }),
        Mode::Squeeze => squeeze_offset(p, s, half_width).map(|offset| SlavePlan { mode, offset }),
        _ => None,
    }
}

fn queue_offset(p: &AvoidParams, s: &SlaveInputs, course: DVec2) -> DVec2 {
    let steps = s.layout.queue_rank(s.id) as f64 - s.layout.queue_rank(s.leader_id) as f64;
    let file = -course * p.spacing_m * steps;
    let frame = Frame { along: course };
    let here = frame.to_local(-s.leader_rel);
    let ahead = here.x - file.dot(course);
    let merge_len = p.spacing_m - 2.0 * p.robot_radius_m;
    let hold = if merge_len > 0.0 {
        (ahead / merge_len).clamp(0.0, 1.0)
    } else if ahead > 0.0 {
        1.0
    } else {
        0.0
    };
    if hold > 0.0 {
        file + frame.left() * (here.y * hold)
    } else {
        file
    }
}

/// A facing pair seen from the slave's own position, along its course.
fn own_pair(p: &AvoidParams, s: &SlaveInputs, course: DVec2) -> Option<PairPlan> {
    let frame = Frame::new(course)?;
    let seen: Vec<Seen> = s
        .obstacles
        .iter()
        .filter_map(usable)
        .map(|(center, radius)| Seen {
            q: frame.to_local(center),
            radius,
        })
        .collect();
    // Where the slave is and where its slot is.
    let slot = frame.to_local(s.leader_rel + s.nominal_offset).y;
    // The master's course line: the leader's place on it is its layout
    // lateral coordinate.
    let leader_lateral = s.layout.coords(s.leader_id).map_or(0.0, |q| q.y);
    let line_y = frame.to_local(s.leader_rel).y - leader_lateral;
    let r = p.robot_radius_m;
    facing_pairs(&PairQuery {
        p,
        seen: &seen,
        horizon: p.lookahead_m,
        band: (slot.min(0.0) - r, slot.max(0.0) + r),
        line_y,
        layout: s.layout,
        formation_tail: false,
        lead: p.spacing_m,
        reach: f64::INFINITY,
    })
    .0
}

/// Squeeze: the leader→self offset with this slave's row (and the leader's)
/// squeezed into the corridor; `None` if this row cannot fit in it.
fn squeeze_offset(p: &AvoidParams, s: &SlaveInputs, half_width: f64) -> Option<DVec2> {
    let layout = s.layout;
    let own = layout.coords(s.id)?;
    let leader = layout.coords(s.leader_id)?;
    let own_y = squeezed_lateral(p, layout, s.id, half_width)?;
    let leader_y = if s.leader_id == layout.master {
        leader.y
    } else {
        squeezed_lateral(p, layout, s.leader_id, half_width).unwrap_or(leader.y)
    };
    let rel = DVec2::new(own.x, own_y) - DVec2::new(leader.x, leader_y);
    Some(layout.frame.to_world(rel))
}

/// Agent `id`'s lateral coordinate (relative to the master's course line) in
/// a row squeezed to fit every circle within `±(half_width − r)`: the row is
/// scaled toward its centre (toward the master, in the master's row, which
/// stays put) and shifted into the corridor, then neighbours closer than the
/// spacing are pushed apart inside it. `None` if the row cannot fit at the
/// spacing, or `id` is unknown.
pub fn squeezed_lateral(
    p: &AvoidParams,
    layout: &FormationLayout,
    id: usize,
    half_width: f64,
) -> Option<f64> {
    let p = p.sanitized();
    if !half_width.is_finite() {
        return None;
    }
    let row = layout.row_of(id, p.robot_radius_m)?;
    let b = half_width - p.robot_radius_m;
    let s = p.spacing_m;
    let mut members: Vec<(usize, f64)> = row.iter().map(|&j| (j, layout.coords[j].y)).collect();
    members.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    let ys: Vec<f64> = members.iter().map(|m| m.1).collect();
    let placed = match members.iter().position(|m| m.0 == layout.master) {
        Some(k) => {
            let ym = ys[k];
            let reach = ys.iter().map(|y| (y - ym).abs()).fold(0.0, f64::max);
            let scale = if reach > b.max(0.0) {
                b.max(0.0) / reach
            } else {
                1.0
            };
            let z: Vec<f64> = ys.iter().map(|y| ym + scale * (y - ym)).collect();
            let right = fit_within(&z[..k], -b, ym - s, s)?;
            let left = fit_within(&z[k + 1..], ym + s, b, s)?;
            let mut all = right;
            all.push(ym);
            all.extend(left);
            all
        }
        None => {
            let (lo, hi) = (ys[0], ys[ys.len() - 1]);
            let width = hi - lo;
            let scale = if width > 2.0 * b.max(0.0) {
                2.0 * b.max(0.0) / width
            } else {
                1.0
            };
            let half = scale * width / 2.0;
            let mid = (lo + hi) / 2.0;
            let centre = if -b + half <= b - half {
                mid.clamp(-b + half, b - half)
            } else {
                0.0
            };
            let z: Vec<f64> = ys.iter().map(|y| centre + scale * (y - mid)).collect();
            fit_within(&z, -b, b, s)?
        }
    };
    members.iter().position(|m| m.0 == id).map(|k| placed[k])
}

/// Ascending targets `z` moved as little as a forward and a backward sweep
/// need to lie in `[lo, hi]` at least `s` apart; `None` if they cannot.
fn fit_within(z: &[f64], lo: f64, hi: f64, s: f64) -> Option<Vec<f64>> {
    if z.is_empty() {
        return Some(Vec::new());
    }
    if lo > hi + FIT_TOL_M || (z.len() - 1) as f64 * s > hi - lo + FIT_TOL_M {
        return None;
    }
    let mut x = z.to_vec();
    let mut floor = lo;
    for v in &mut x {
        *v = v.max(floor);
        floor = *v + s;
    }
    let mut ceiling = hi;
    for v in x.iter_mut().rev() {
        *v = v.min(ceiling);
        ceiling = *v - s;
    }
    Some(x)
}

/// Strategy 1 for this slave's row (see [`SlavePlanner`]); the leader→self
/// offset if this slave or its leader moves. `event` is the event under way,
/// updated.
fn strategy1(p: &AvoidParams, s: &SlaveInputs, event: &mut Option<RowEvent>) -> Option<DVec2> {
    let layout = s.layout;
    let frame = layout.frame;
    let r = p.robot_radius_m;
    let (Some(leader), Some(_), Some(row)) = (
        layout.coords(s.leader_id),
        layout.coords(s.id),
        layout.row_of(s.id, r),
    ) else {
        *event = None;
        return None;
    };
    // This slave's slot, in the frame anchored at the leader's nominal place.
    let slot = leader + frame.to_local(s.nominal_offset);
    let members: Vec<(usize, DVec2)> = row
        .iter()
        .map(|&j| (j, if j == s.id { slot } else { layout.coords[j] }))
        .collect();
    let obstacles: Vec<Seen> = s
        .obstacles
        .iter()
        .filter_map(usable)
        .map(|(center, radius)| Seen {
            q: leader + frame.to_local(center - s.leader_rel),
            radius,
        })
        .collect();
    // Followers lag their slots: keep avoiding one radius longer.
    let threat = |o: &Seen, at: DVec2| in_window(o.q - at, o.radius, p, p.lookahead_m, r);
    let still = |o: &Seen| {
        members
            .iter()
            .any(|&(_, at)| in_release_window(o.q - at, o.radius, p, p.lookahead_m, r))
    };
    let fresh = (0..obstacles.len())
        .filter(|&k| members.iter().any(|&(_, at)| threat(&obstacles[k], at)))
        .min_by(|&a, &b| obstacles[a].q.x.total_cmp(&obstacles[b].q.x));
    let kept = event.as_ref().and_then(|e| {
        (0..obstacles.len())
            .filter(|&k| same_obstacle(&obstacles[k], &e.obstacle))
            .min_by(|&a, &b| {
                let d = |k: usize| (obstacles[k].q - e.obstacle.q).length();
                d(a).total_cmp(&d(b))
            })
            .filter(|&k| still(&obstacles[k]))
    });
    let (target_index, latched) = match (kept, fresh) {
        (Some(k), Some(f)) if obstacles[f].q.x < obstacles[k].q.x - p.margin_m => (f, None),
        (Some(k), _) => (k, event.as_ref().map(|e| e.sides.clone())),
        (None, Some(f)) => (f, None),
        (None, None) => {
            *event = None;
            return None;
        }
    };
    let target = obstacles[target_index];
    let lo = target.q.y - target.radius - p.margin_m;
    let hi = target.q.y + target.radius + p.margin_m;
    let master = layout.master;
    let master_y = layout.coords[master].y;
    // The master's step aside, laterally; only the master broadcasts one.
    let step = if s.leader_id == master && s.leader_shift.is_finite() {
        frame.to_local(s.leader_shift).y
    } else {
        0.0
    };
    // Where each member starts from: on the side the master steps to, out
    // with the master.
    let base = |j: usize, at: DVec2| {
        let side = at.y - master_y;
        if j == master || (step != 0.0 && side * step > 0.0) {
            at.y + step
        } else {
            at.y
        }
    };
    let ys: Vec<f64> = members.iter().map(|&(j, at)| base(j, at)).collect();
    let blocked = |k: usize, y: f64| {
        let (j, at) = members[k];
        if j == master || y == ys[k] {
            return false;
        }
        let own_side = at.y - master_y;
        let crosses = own_side * (y - master_y) < 0.0;
        let conflicts = obstacles
            .iter()
            .enumerate()
            .any(|(i, o)| i != target_index && threat(o, DVec2::new(at.x, y)));
        crosses || conflicts
    };
    let previous = |j: usize| {
        latched
            .as_ref()
            .and_then(|l| l.iter().find(|m| m.0 == j).copied())
    };
    let sides: Vec<f64> = match &latched {
        Some(_) => members
            .iter()
            .zip(&ys)
            .map(|(&(j, _), &y)| previous(j).map_or_else(|| default_side(y, target.q.y), |m| m.1))
            .collect(),
        None => {
            let mut sides: Vec<f64> = ys.iter().map(|&y| default_side(y, target.q.y)).collect();
            for k in 0..members.len() {
                let packed = pack_sides(&ys, &sides, lo, hi, r, p.spacing_m);
                if blocked(k, packed[k]) {
                    let mut other = sides.clone();
                    other[k] = -other[k];
                    let repacked = pack_sides(&ys, &other, lo, hi, r, p.spacing_m);
                    if !blocked(k, repacked[k]) {
                        sides = other;
                    }
                }
            }
            sides
        }
    };
    let mut packed = pack_sides(&ys, &sides, lo, hi, r, p.spacing_m);
    let mut ids: Vec<usize> = members.iter().map(|m| m.0).collect();
    let mut kept_sides = sides.clone();
    if let Some(k) = ids.iter().position(|&j| j == master)
        && packed[k] != ys[k]
    {
        // The master is in the way itself (it avoids by strategy 2): pack the
        // slaves without it.
        let mut ys = ys.clone();
        ys.remove(k);
        kept_sides.remove(k);
        ids.remove(k);
        packed = pack_sides(&ys, &kept_sides, lo, hi, r, p.spacing_m);
    }
    // Only ever further away while the event lasts.
    for (k, &j) in ids.iter().enumerate() {
        if let Some((_, side, last)) = previous(j) {
            packed[k] = side * (side * packed[k]).max(side * last);
        }
    }
    *event = Some(RowEvent {
        obstacle: target,
        sides: ids
            .iter()
            .zip(kept_sides.iter().zip(&packed))
            .map(|(&j, (&side, &y))| (j, side, y))
            .collect(),
    });
    let y_of = |id: usize| ids.iter().position(|&j| j == id).map(|k| packed[k]);
    let own_y = y_of(s.id)?;
    // Offsets are from the leader's place on its line: a master's own step
    // is its business (already subtracted from `leader_rel`).
    let leader_y = if s.leader_id == master {
        leader.y
    } else {
        y_of(s.leader_id).unwrap_or(leader.y)
    };
    if own_y == slot.y && leader_y == leader.y {
        return None;
    }
    Some(frame.to_world(DVec2::new(slot.x, own_y) - DVec2::new(leader.x, leader_y)))
}

/// The side a member at lateral `y` packs to, away from an obstacle centre
/// at lateral `o`; a centre on the member's line: the side the master steps
/// to.
fn default_side(y: f64, o: f64) -> f64 {
    if y > o {
        1.0
    } else if y < o {
        -1.0
    } else {
        away_side(o)
    }
}

/// [`pack_row`] for the members packing left (`sides ≥ 0`) and, apart, for
/// those packing right; the two groups end on either side of `(lo, hi)`.
fn pack_sides(ys: &[f64], sides: &[f64], lo: f64, hi: f64, r: f64, spacing: f64) -> Vec<f64> {
    let mut out = ys.to_vec();
    for away in [1.0, -1.0] {
        let idx: Vec<usize> = (0..ys.len())
            .filter(|&i| (sides[i] >= 0.0) == (away > 0.0))
            .collect();
        let group: Vec<f64> = idx.iter().map(|&i| ys[i]).collect();
        for (k, y) in pack_row(&group, lo, hi, r, spacing, away)
            .into_iter()
            .enumerate()
        {
            out[idx[k]] = y;
        }
    }
    out
}

/// The CONVENTIONS.md strategy-1 construction, exact: `u = unit(sc_other − sc)`;
/// `A = O + R_o·u`; `SP1` = projection of A on the line sc–sc_other;
/// `safe = SP1 + r·u`. Coincident slaves fall back to `u` pointing from the
/// obstacle to the slave (then world +x).
///
/// ```
/// use formica_agents::avoidance::safe_position;
/// use glam::DVec2;
/// // CONVENTIONS.md, in cm: A = (75, 150), SP1 = (75, 0).
/// let safe = safe_position(
///     DVec2::new(100.0, 0.0),
///     DVec2::new(-100.0, 0.0),
///     DVec2::new(110.0, 150.0),
///     35.0,
///     32.0,
/// );
/// assert_eq!(safe, DVec2::new(43.0, 0.0));
/// ```
pub fn safe_position(
    sc: DVec2,
    sc_other: DVec2,
    obstacle: DVec2,
    obstacle_radius_m: f64,
    robot_radius_m: f64,
) -> DVec2 {
    let u = unit(sc_other - sc)
        .or_else(|| unit(sc - obstacle))
        .unwrap_or(DVec2::X);
    let a = obstacle + u * obstacle_radius_m;
    let sp1 = sc + u * (a - sc).dot(u);
    sp1 + u * robot_radius_m
}

/// Row packing on a lateral axis: `lateral[i]` nominal lateral coordinates of
/// one row's members; the obstacle blocks the open interval `(lo, hi)`.
/// Members whose circles (±r) intersect it move out to the side `away` (+1 or
/// −1; anything not negative reads as +1) to just clear it; members on the
/// other side that are clear stay put. Members on the `away` side are pushed
/// outward only as far as spacing needs: neighbours stay at least
/// `spacing_m` apart, or as far apart as they were if they were closer and
/// neither was moved off the obstacle. Returns new coordinates, same order;
/// equal coordinates are ordered by index. Degenerate input (`lo ≥ hi`,
/// anything non-finite) is returned unchanged.
///
/// ```
/// use formica_agents::avoidance::pack_row;
/// // Blocked (−0.4, 0.4): the middle member goes right of it, pushing the
/// // right one out to keep 0.69.
/// let out = pack_row(&[-1.0, 0.1, 1.0], -0.4, 0.4, 0.32, 0.69, 1.0);
/// assert_eq!(out[0], -1.0);
/// assert!((out[1] - 0.72).abs() < 1e-12);
/// assert!((out[2] - 1.41).abs() < 1e-12);
/// ```
pub fn pack_row(
    lateral: &[f64],
    lo: f64,
    hi: f64,
    robot_radius_m: f64,
    spacing_m: f64,
    away: f64,
) -> Vec<f64> {
    let mut out = lateral.to_vec();
    let finite = lo.is_finite() && hi.is_finite() && lateral.iter().all(|y| y.is_finite());
    if !finite || lo >= hi {
        return out;
    }
    let r = non_negative(robot_radius_m);
    let s = non_negative(spacing_m);
    // Mirror so that members always move toward +.
    let sign = if away < 0.0 { -1.0 } else { 1.0 };
    let (lo, hi) = if sign > 0.0 { (lo, hi) } else { (-hi, -lo) };
    let ys: Vec<f64> = lateral.iter().map(|y| y * sign).collect();
    let hit = |y: f64| y - r < hi && y + r > lo;
    if !ys.iter().any(|&y| hit(y)) {
        return out;
    }
    let mut order: Vec<usize> = (0..ys.len()).collect();
    order.sort_by(|&a, &b| ys[a].total_cmp(&ys[b]).then(a.cmp(&b)));
    // Ascending: first the members clear below, then the hit ones, then the
    // members clear above.
    let mut below_top: Option<f64> = None;
    let mut previous: Option<(f64, f64, bool)> = None; // (new, nominal, hit)
    for i in order {
        let y = ys[i];
        let h = hit(y);
        if !h && y + r <= lo {
            below_top = Some(y);
            continue;
        }
        let mut x = if h { hi + r } else { y };
        match previous {
            Some((px, py, ph)) => {
                let gap = if ph || h { s } else { s.min(y - py) };
                x = x.max(px + gap);
            }
            None => {
                if let Some(top) = below_top {
                    let gap = if h { s } else { s.min(y - top) };
                    x = x.max(top + gap);
                }
            }
        }
        previous = Some((x, y, h));
        out[i] = x * sign;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const R_OBS: f64 = 0.35;

    fn params() -> AvoidParams {
        AvoidParams::default()
    }

    fn obstacle(x: f64, y: f64, radius_m: f64) -> ObstacleView {
        ObstacleView {
            center: DVec2::new(x, y),
            radius_m,
        }
    }

    /// The paper's triangle: master in front, two slaves 0.8 m behind, ±0.6 m.
    fn triangle() -> Vec<DVec2> {
        vec![DVec2::ZERO, DVec2::new(-0.8, 0.6), DVec2::new(-0.8, -0.6)]
    }

    fn close(a: DVec2, b: DVec2) -> bool {
        (a - b).length() < 1e-9
    }

    #[test]
    fn safe_position_reproduces_conventions_example() {
        let safe = safe_position(
            DVec2::new(100.0, 0.0),
            DVec2::new(-100.0, 0.0),
            DVec2::new(110.0, 150.0),
            35.0,
            32.0,
        );
        assert_eq!(safe, DVec2::new(43.0, 0.0));
    }

    #[test]
    fn safe_position_is_total_for_coincident_slaves() {
        let sc = DVec2::new(1.0, 0.0);
        let safe = safe_position(sc, sc, DVec2::new(1.5, 0.0), 0.35, 0.32);
        assert!(safe.is_finite());
        // Away from the obstacle.
        assert!(safe.x < 1.5 - 0.35);
        let degenerate = safe_position(sc, sc, sc, 0.35, 0.32);
        assert!(degenerate.is_finite());
    }

    #[test]
    fn threat_test_boundaries() {
        let p = params();
        let lateral = R_OBS + p.robot_radius_m + p.margin_m / 2.0;
        let rear = R_OBS + p.robot_radius_m;
        let sees = |x: f64, y: f64| threatens(&p, DVec2::X, &obstacle(x, y, R_OBS));
        // Exactly on the course line, ahead.
        assert!(sees(1.0, 0.0));
        // Lateral: inside, exactly at, just outside the half-margin band.
        assert!(sees(1.0, lateral - 1e-6));
        assert!(sees(1.0, -(lateral - 1e-6)));
        assert!(!sees(1.0, lateral));
        assert!(!sees(1.0, lateral + 1e-6));
        assert!(!sees(1.0, -(lateral + 1e-6)));
        // Behind: alongside still counts, one circle behind does not.
        assert!(sees(-rear + 1e-6, 0.0));
        assert!(!sees(-rear, 0.0));
        assert!(!sees(-rear - 1e-6, 0.0));
        // Lookahead.
        assert!(sees(p.lookahead_m - 1e-6, 0.0));
        assert!(!sees(p.lookahead_m, 0.0));
        assert!(!sees(p.lookahead_m + 1.0, 0.0));
        // Along another course: rotated world axes.
        assert!(threatens(&p, DVec2::Y, &obstacle(0.0, 1.0, R_OBS)));
        assert!(!threatens(&p, DVec2::Y, &obstacle(1.0, 0.0, R_OBS)));
        // Degenerate: no course, non-finite obstacle.
        assert!(!threatens(&p, DVec2::ZERO, &obstacle(1.0, 0.0, R_OBS)));
        assert!(!threatens(&p, DVec2::X, &obstacle(f64::NAN, 0.0, R_OBS)));
    }

    /// Two 0.35 m circles at x = 2, `gap` apart, the gap centred on the course.
    fn pair_with_gap(gap: f64) -> [ObstacleView; 2] {
        pair_at(gap, 0.0)
    }

    /// Two 0.35 m circles at x = 2, `gap` apart about lateral `centre`.
    fn pair_at(gap: f64, centre: f64) -> [ObstacleView; 2] {
        let y = gap / 2.0 + R_OBS;
        [
            obstacle(2.0, centre + y, R_OBS),
            obstacle(2.0, centre - y, R_OBS),
        ]
    }

    /// The spec's C: midpoint of A and B on the segment O1–O2.
    fn gap_centre(a: ObstacleView, b: ObstacleView) -> DVec2 {
        let u = (b.center - a.center).normalize();
        ((a.center + u * a.radius_m) + (b.center - u * b.radius_m)) / 2.0
    }

    #[test]
    fn facing_pair_mode_follows_the_fit_rules() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let (r, m, s) = (p.robot_radius_m, p.margin_m, p.spacing_m);
        // Thresholds of the triangle: extent 1.2 + 2r; one row of two slaves.
        let pass = 1.2 + 2.0 * r + 2.0 * m;
        let squeeze = 2.0 * s - s + 2.0 * r + 2.0 * m;
        let queue = 2.0 * r + 2.0 * m;
        let cases = [
            (pass + 0.01, Mode::Pass),
            (pass - 0.01, Mode::Squeeze),
            (squeeze + 0.01, Mode::Squeeze),
            (squeeze - 0.01, Mode::Queue),
            (queue + 0.01, Mode::Queue),
            (queue - 0.01, Mode::AvoidMaster),
        ];
        // The gap 0.3 m left of the course, so that even a passable pair
        // threatens the formation's band (a centred one it would clear).
        let centre = 0.3;
        for (gap, expected) in cases {
            let pair = pair_at(gap, centre);
            let plan = plan_master(&p, DVec2::X, DVec2::new(5.0, 0.0), &layout, &pair);
            assert_eq!(plan.mode, expected, "gap {gap}");
            let via = plan.via.expect("a via");
            if expected == Mode::AvoidMaster {
                // Around the grouped circle, not through the gap.
                let grouped = DVec2::new(2.0, centre);
                let radius = gap / 2.0 + 2.0 * R_OBS;
                assert!(
                    segment_distance(DVec2::ZERO, via, grouped) >= radius + r - 1e-9,
                    "gap {gap}: {via}"
                );
                continue;
            }
            assert!(close(via, gap_centre(pair[0], pair[1])), "gap {gap}: {via}");
            assert!(close(via, DVec2::new(2.0, centre)));
            let expected_half_width = if expected == Mode::Squeeze {
                gap / 2.0 - m
            } else {
                0.0
            };
            assert!((plan.corridor_half_width_m - expected_half_width).abs() < 1e-12);
        }
        // Centred, a passable pair clears the band by a full margin: no event.
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(5.0, 0.0),
            &layout,
            &pair_with_gap(pass + 0.01),
        );
        assert_eq!(plan.mode, Mode::Formation);
        // Centred, the others are decided alike.
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(5.0, 0.0),
            &layout,
            &pair_with_gap(squeeze + 0.01),
        );
        assert_eq!(plan.mode, Mode::Squeeze);
        assert!(close(plan.via.unwrap(), DVec2::new(2.0, 0.0)));
        assert_eq!(gap_mode(&p, &layout, pass + 1e-6), Some(Mode::Pass));
        assert_eq!(gap_mode(&p, &layout, pass - 1e-6), Some(Mode::Squeeze));
        assert_eq!(gap_mode(&p, &layout, squeeze + 1e-6), Some(Mode::Squeeze));
        assert_eq!(gap_mode(&p, &layout, squeeze - 1e-6), Some(Mode::Queue));
        assert_eq!(gap_mode(&p, &layout, queue + 1e-6), Some(Mode::Queue));
        assert_eq!(gap_mode(&p, &layout, queue - 1e-6), None);
        assert_eq!(gap_mode(&p, &layout, f64::NAN), None);
        assert_eq!(layout.max_row_len(r), 2);
    }

    #[test]
    fn facing_pair_centre_with_unequal_radii_and_rotated_course() {
        let p = params();
        let course = DVec2::new(1.0, 1.0).normalize();
        let layout = FormationLayout::new(&triangle(), course);
        let frame = Frame::new(course).unwrap();
        // Abreast along the course, radii 0.2 and 0.5, gap 1.0.
        let a = ObstacleView {
            center: frame.to_world(DVec2::new(2.0, 0.7)),
            radius_m: 0.2,
        };
        let b = ObstacleView {
            center: frame.to_world(DVec2::new(2.0, -0.8)),
            radius_m: 0.5,
        };
        let plan = plan_master(&p, course, course * 6.0, &layout, &[a, b]);
        assert_eq!(plan.mode, Mode::Queue);
        let c = gap_centre(a, b);
        assert!(close(plan.via.unwrap(), c));
        // Not the midpoint of the centres: the radii differ.
        assert!((c - (a.center + b.center) / 2.0).length() > 0.1);
    }

    #[test]
    fn pairs_and_obstacles_beyond_the_waypoint_are_ignored() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let pair = pair_with_gap(1.0);
        let plan = plan_master(&p, DVec2::X, DVec2::new(1.5, 0.0), &layout, &pair);
        assert_eq!(plan.mode, Mode::Formation);
        assert_eq!(plan.via, None);
        let single = [obstacle(2.0, 0.0, R_OBS)];
        let plan = plan_master(&p, DVec2::X, DVec2::new(1.5, 0.0), &layout, &single);
        assert_eq!(plan.mode, Mode::Formation);
        // The via never lies beyond the waypoint.
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(1.0, 0.0),
            &layout,
            &[obstacle(0.9, 0.0, R_OBS)],
        );
        assert_eq!(plan.mode, Mode::AvoidMaster);
        assert!(plan.via.unwrap().x <= 1.0 + 1e-12);
    }

    #[test]
    fn a_staggered_pair_is_judged_by_its_lateral_gap() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        // |O1O2| − 2R ≈ 1.69 would squeeze (≥ 1.43), but across the course
        // only 1.3 is free: a queue.
        let a = obstacle(0.5, 1.0, R_OBS);
        let b = obstacle(0.5 + 1.3, -1.0, R_OBS);
        let spec_gap = (b.center - a.center).length() - 2.0 * R_OBS;
        assert!(spec_gap > 1.6);
        let plan = plan_master(&p, DVec2::X, DVec2::new(6.0, 0.0), &layout, &[a, b]);
        assert_eq!(plan.mode, Mode::Queue);
        assert!(plan.via.unwrap().y.abs() < 1e-12);
    }

    #[test]
    fn master_detours_beside_an_obstacle_on_its_course() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let rho = R_OBS + p.robot_radius_m + p.margin_m;
        // Far: the paper's point, left of an obstacle exactly on the course.
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(6.0, 0.0),
            &layout,
            &[obstacle(2.1, 0.0, R_OBS)],
        );
        assert_eq!(plan.mode, Mode::AvoidMaster);
        assert!(close(plan.via.unwrap(), DVec2::new(2.1, rho)));
        // Right of an obstacle a little to the left.
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(6.0, 0.0),
            &layout,
            &[obstacle(2.1, 0.1, R_OBS)],
        );
        assert!(close(plan.via.unwrap(), DVec2::new(2.1, 0.1 - rho)));
        // Near: the paper's segment would cut the circle; the tangent does not.
        let o = obstacle(1.0, 0.1, R_OBS);
        let plan = plan_master(&p, DVec2::X, DVec2::new(6.0, 0.0), &layout, &[o]);
        let via = plan.via.unwrap();
        assert!(via.y < 0.0);
        assert!(segment_distance(DVec2::ZERO, via, o.center) >= rho - 1e-9);
        assert!(via.length() >= rho - 1e-9);
    }

    #[test]
    fn master_ignores_obstacles_that_threaten_only_slaves() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let plan = plan_master(
            &p,
            DVec2::X,
            DVec2::new(6.0, 0.0),
            &layout,
            &[obstacle(2.0, -0.75, R_OBS)],
        );
        assert_eq!(
            plan,
            MasterPlan {
                mode: Mode::Formation,
                via: None,
                corridor_half_width_m: 0.0
            }
        );
    }

    #[test]
    fn master_inside_an_obstacle_moves_away_from_its_centre() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        for o in [
            obstacle(0.1, 0.05, R_OBS),
            obstacle(0.0, 0.0, R_OBS),
            obstacle(0.2, 0.0, R_OBS),
        ] {
            let plan = plan_master(&p, DVec2::X, DVec2::new(6.0, 0.0), &layout, &[o]);
            assert_eq!(plan.mode, Mode::AvoidMaster);
            let via = plan.via.unwrap();
            assert!(via.is_finite() && via.length() > 0.1);
            assert!((via - o.center).length() > o.center.length(), "{via}");
        }
    }

    #[test]
    fn degenerate_inputs_are_total() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let clear = MasterPlan {
            mode: Mode::Formation,
            via: None,
            corridor_half_width_m: 0.0,
        };
        let o = [obstacle(1.0, 0.0, R_OBS)];
        assert_eq!(plan_master(&p, DVec2::ZERO, DVec2::X, &layout, &o), clear);
        assert_eq!(plan_master(&p, DVec2::NAN, DVec2::X, &layout, &o), clear);
        assert_eq!(
            plan_master(&p, DVec2::X, DVec2::X * 5.0, &layout, &[]),
            clear
        );
        assert_eq!(plan_master(&p, DVec2::X, DVec2::ZERO, &layout, &o), clear);
        let junk = [
            obstacle(f64::NAN, 0.0, 0.3),
            obstacle(1.0, 0.0, f64::INFINITY),
        ];
        assert_eq!(
            plan_master(&p, DVec2::X, DVec2::X * 5.0, &layout, &junk),
            clear
        );
        // Zero-width gap and touching circles: grouped, avoided, finite.
        for gap in [0.0, -0.2] {
            let plan = plan_master(&p, DVec2::X, DVec2::X * 5.0, &layout, &pair_with_gap(gap));
            assert_eq!(plan.mode, Mode::AvoidMaster);
            assert!(plan.via.unwrap().is_finite());
        }
        // Coincident circles.
        let plan = plan_master(&p, DVec2::X, DVec2::X * 5.0, &layout, &[o[0], o[0]]);
        assert!(plan.via.unwrap().is_finite());
        // Zero parameters.
        let zero = AvoidParams {
            robot_radius_m: 0.0,
            margin_m: 0.0,
            lookahead_m: 0.0,
            spacing_m: 0.0,
        };
        assert_eq!(plan_master(&zero, DVec2::X, DVec2::X, &layout, &o), clear);
        let nan = AvoidParams {
            robot_radius_m: f64::NAN,
            margin_m: f64::NAN,
            lookahead_m: f64::NAN,
            spacing_m: f64::NAN,
        };
        assert_eq!(plan_master(&nan, DVec2::X, DVec2::X, &layout, &o), clear);

        let nominal = DVec2::new(-0.8, 0.6);
        let slave = |course: DVec2, obstacles: &[ObstacleView], mode: Mode| {
            plan_slave(
                &p,
                &SlaveInputs {
                    id: 1,
                    leader_id: 0,
                    leader_rel: -nominal,
                    course,
                    nominal_offset: nominal,
                    layout: &layout,
                    leader_mode: mode,
                    corridor_half_width_m: f64::NAN,
                    leader_shift: DVec2::ZERO,
                    obstacles,
                },
            )
        };
        let formation = SlavePlan {
            mode: Mode::Formation,
            offset: nominal,
        };
        assert_eq!(slave(DVec2::ZERO, &o, Mode::Queue), formation);
        assert_eq!(slave(DVec2::X, &[], Mode::Formation), formation);
        // A NaN corridor is ignored, not propagated.
        assert_eq!(slave(DVec2::X, &[], Mode::Squeeze), formation);
        // Inside an obstacle: moves out of it, finite.
        let inside = slave(DVec2::X, &[obstacle(0.05, 0.0, R_OBS)], Mode::Formation);
        assert_eq!(inside.mode, Mode::AvoidSlave);
        assert!(inside.offset.is_finite());
        let own = inside.offset - nominal; // displacement of this slave
        assert!((own.y.abs() - (R_OBS + p.margin_m + p.robot_radius_m)).abs() < 0.06);
        // Unknown ids.
        let lost = plan_slave(
            &p,
            &SlaveInputs {
                id: 9,
                leader_id: 7,
                leader_rel: DVec2::X,
                course: DVec2::X,
                nominal_offset: nominal,
                layout: &layout,
                leader_mode: Mode::Formation,
                corridor_half_width_m: 0.0,
                leader_shift: DVec2::ZERO,
                obstacles: &o,
            },
        );
        assert_eq!(
            lost,
            SlavePlan {
                mode: Mode::Formation,
                offset: nominal
            }
        );
        let empty = FormationLayout::new(&[], DVec2::ZERO);
        assert_eq!(empty.max_row_len(0.32), 0);
        assert_eq!(empty.lateral_extent(0.32), (0.0, 0.0));
        assert_eq!(empty.queue_rank(3), 0);
    }

    #[test]
    fn slave_strategy1_reproduces_conventions_example() {
        // CONVENTIONS.md in cm: slaves at (±100, 0), course +y, obstacle
        // (110, 150) of radius 35; the master leads 100 cm ahead.
        let p = AvoidParams {
            robot_radius_m: 32.0,
            margin_m: 0.0,
            lookahead_m: 220.0,
            spacing_m: 69.0,
        };
        let master = DVec2::new(0.0, 100.0);
        let (sc, sc_other) = (DVec2::new(100.0, 0.0), DVec2::new(-100.0, 0.0));
        let o = DVec2::new(110.0, 150.0);
        let layout = FormationLayout::new(&[DVec2::ZERO, sc - master, sc_other - master], DVec2::Y);
        let plan = |id: usize, at: DVec2| {
            plan_slave(
                &p,
                &SlaveInputs {
                    id,
                    leader_id: 0,
                    leader_rel: master - at,
                    course: DVec2::Y,
                    nominal_offset: at - master,
                    layout: &layout,
                    leader_mode: Mode::Formation,
                    corridor_half_width_m: 0.0,
                    leader_shift: DVec2::ZERO,
                    obstacles: &[ObstacleView {
                        center: o - at,
                        radius_m: 35.0,
                    }],
                },
            )
        };
        let threatened = plan(1, sc);
        assert_eq!(threatened.mode, Mode::AvoidSlave);
        let safe = master + threatened.offset;
        assert!(close(safe, DVec2::new(43.0, 0.0)), "{safe}");
        assert!(close(safe, safe_position(sc, sc_other, o, 35.0, 32.0)));
        // The other slave is clear and far enough: it holds its offset.
        assert_eq!(
            plan(2, sc_other),
            SlavePlan {
                mode: Mode::Formation,
                offset: sc_other - master
            }
        );
    }

    /// Agent `id` at its nominal place `at` behind a master at the origin of
    /// its course line (stepped aside by `shift`), seeing `obstacles` given
    /// in that frame.
    fn slave_at<'a>(
        id: usize,
        at: DVec2,
        layout: &'a FormationLayout,
        shift: DVec2,
        obstacles: &'a [ObstacleView],
    ) -> SlaveInputs<'a> {
        SlaveInputs {
            id,
            leader_id: 0,
            leader_rel: -at,
            course: layout.course(),
            nominal_offset: at,
            layout,
            leader_mode: Mode::Formation,
            corridor_half_width_m: 0.0,
            leader_shift: shift,
            obstacles,
        }
    }

    /// Obstacles given in the master's frame, as seen from `at`.
    fn seen_from(at: DVec2, obstacles: &[(DVec2, f64)]) -> Vec<ObstacleView> {
        obstacles
            .iter()
            .map(|&(c, radius_m)| ObstacleView {
                center: c - at,
                radius_m,
            })
            .collect()
    }

    #[test]
    fn a_row_splits_at_the_obstacle_centre_line() {
        // A row of three behind the master, an obstacle just left of the
        // middle one: every member packs away from the obstacle's centre
        // line, so the middle one goes right and pushes the right one out;
        // the left one, whose circle meets the blocked interval (0.8 − r <
        // 0.1 + R + m), steps left. Nobody crosses the obstacle. (Packing
        // the whole row to its cheaper side sent the middle one across it.)
        // Each computes this on its own.
        let p = params();
        let nominal = vec![
            DVec2::ZERO,
            DVec2::new(-0.8, 0.8),
            DVec2::new(-0.8, 0.0),
            DVec2::new(-0.8, -0.8),
        ];
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let o = DVec2::new(1.0, 0.1);
        let k = R_OBS + p.margin_m + p.robot_radius_m;
        let expected = [o.y + k, o.y - k, o.y - k - p.spacing_m];
        for (id, &at) in nominal.iter().enumerate().skip(1) {
            let seen = seen_from(at, &[(o, R_OBS)]);
            let plan = plan_slave(&p, &slave_at(id, at, &layout, DVec2::ZERO, &seen));
            assert_eq!(plan.mode, Mode::AvoidSlave, "id {id}");
            assert!(
                close(plan.offset, DVec2::new(-0.8, expected[id - 1])),
                "id {id}: {}",
                plan.offset
            );
            assert!(
                (plan.offset.y - o.y) * (at.y - o.y) > 0.0,
                "id {id} crossed"
            );
        }
        // The paper's triangle with the obstacle between the slaves, a little
        // right of the master's course: the slaves open up around it.
        let nominal = triangle();
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let o = DVec2::new(0.7, -0.05);
        for (id, side) in [(1, 1.0), (2, -1.0)] {
            let at = nominal[id];
            let seen = seen_from(at, &[(o, R_OBS)]);
            let plan = plan_slave(&p, &slave_at(id, at, &layout, DVec2::ZERO, &seen));
            assert_eq!(plan.mode, Mode::AvoidSlave);
            assert!(close(plan.offset, DVec2::new(-0.8, o.y + side * k)), "{id}");
        }
    }

    #[test]
    fn a_member_packs_the_other_way_only_if_its_way_is_blocked() {
        let p = params();
        let k = R_OBS + p.margin_m + p.robot_radius_m;
        // Between the master's course line and the obstacle: away from the
        // obstacle is across the master's path, so it goes round outside.
        let nominal = vec![DVec2::ZERO, DVec2::new(-0.8, 0.3), DVec2::new(-0.8, -1.0)];
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let o = DVec2::new(1.0, 0.5);
        let at = nominal[1];
        let seen = seen_from(at, &[(o, R_OBS)]);
        let mut planner = SlavePlanner::default();
        let plan = planner.plan(&p, &slave_at(1, at, &layout, DVec2::ZERO, &seen));
        assert_eq!(plan.mode, Mode::AvoidSlave);
        assert!(
            close(plan.offset, DVec2::new(-0.8, o.y + k)),
            "{}",
            plan.offset
        );
        assert_eq!(planner.side_of(1), Some(1.0));
        // Right of the obstacle, the way out right runs into a second one:
        // left of the first instead.
        let nominal = vec![DVec2::ZERO, DVec2::new(-0.8, 1.5), DVec2::new(-0.8, -1.2)];
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let at = nominal[2];
        let first = DVec2::new(1.0, -1.0);
        let second = DVec2::new(1.0, -2.3);
        let seen = seen_from(at, &[(first, R_OBS), (second, R_OBS)]);
        let plan = plan_slave(&p, &slave_at(2, at, &layout, DVec2::ZERO, &seen));
        assert_eq!(plan.mode, Mode::AvoidSlave);
        assert!(
            close(plan.offset, DVec2::new(-0.8, first.y + k)),
            "{}",
            plan.offset
        );
        // Without the second one: right, away from the first.
        let seen = seen_from(at, &[(first, R_OBS)]);
        let plan = plan_slave(&p, &slave_at(2, at, &layout, DVec2::ZERO, &seen));
        assert!(
            close(plan.offset, DVec2::new(-0.8, first.y - k)),
            "{}",
            plan.offset
        );
    }

    #[test]
    fn a_slave_keeps_its_side_and_never_moves_back_during_an_event() {
        let p = params();
        let k = R_OBS + p.margin_m + p.robot_radius_m;
        let nominal = vec![DVec2::ZERO, DVec2::new(-0.8, 1.2), DVec2::new(-0.8, -0.6)];
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let at = nominal[1];
        let mut planner = SlavePlanner::default();
        let plan_with = |planner: &mut SlavePlanner, o: DVec2, radius: f64| {
            let seen = seen_from(at, &[(o, radius)]);
            planner.plan(&p, &slave_at(1, at, &layout, DVec2::ZERO, &seen))
        };
        // Seen first just right of the slave's line: it packs left.
        let first = plan_with(&mut planner, DVec2::new(1.0, 1.15), R_OBS);
        assert_eq!(first.mode, Mode::AvoidSlave);
        assert!(close(first.offset, DVec2::new(-0.8, 1.15 + k)));
        // Seen whole, its centre is just left of the line: without memory
        // the slave would cross it to the right; it keeps left.
        let o = DVec2::new(0.99, 1.25);
        let fresh = plan_slave(
            &p,
            &slave_at(1, at, &layout, DVec2::ZERO, &seen_from(at, &[(o, R_OBS)])),
        );
        assert!(fresh.offset.y < o.y);
        let kept = plan_with(&mut planner, o, R_OBS);
        assert!(
            close(kept.offset, DVec2::new(-0.8, o.y + k)),
            "{}",
            kept.offset
        );
        // A smaller estimate does not bring it back toward the obstacle.
        let smaller = plan_with(&mut planner, DVec2::new(0.98, 1.22), 0.25);
        assert_eq!(smaller.offset, kept.offset);
        // Behind the row: the event is over.
        let mut o = DVec2::new(0.98, 1.22);
        while o.x > -2.0 {
            o.x -= 0.1;
            let plan = plan_with(&mut planner, o, R_OBS);
            assert!(
                plan.mode == Mode::Formation || plan.offset == kept.offset,
                "{o}"
            );
        }
        let over = plan_with(&mut planner, o, R_OBS);
        assert_eq!(over.mode, Mode::Formation);
        assert_eq!(planner.side_of(1), None);
    }

    #[test]
    fn a_slave_event_is_kept_within_the_release_window() {
        let p = params();
        let nominal = triangle();
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let at = nominal[1];
        let entry = R_OBS + p.robot_radius_m + p.margin_m / 2.0;
        let mut planner = SlavePlanner::default();
        let plan_with = |planner: &mut SlavePlanner, lateral: f64| {
            let seen = seen_from(at, &[(DVec2::new(1.0, at.y + lateral), R_OBS)]);
            planner.plan(&p, &slave_at(1, at, &layout, DVec2::ZERO, &seen))
        };
        let in_band = entry + p.margin_m / 4.0;
        assert_eq!(
            plan_with(&mut SlavePlanner::default(), in_band).mode,
            Mode::Formation
        );
        assert_eq!(plan_with(&mut planner, entry - 0.01).mode, Mode::AvoidSlave);
        assert_eq!(plan_with(&mut planner, in_band).mode, Mode::AvoidSlave);
        assert_eq!(
            plan_with(&mut planner, entry + p.margin_m).mode,
            Mode::Formation
        );
    }

    #[test]
    fn a_slave_on_the_side_the_master_steps_to_keeps_its_distance() {
        let p = params();
        let nominal = triangle();
        let layout = FormationLayout::new(&nominal, DVec2::X);
        // Right of the course, in the way of the right slave: the master has
        // stepped 0.4 m left of its line.
        let o = DVec2::new(0.7, -0.3);
        let shift = DVec2::new(0.0, 0.4);
        let at = nominal[1];
        let seen = seen_from(at, &[(o, R_OBS)]);
        let plan = plan_slave(&p, &slave_at(1, at, &layout, shift, &seen));
        assert_eq!(plan.mode, Mode::AvoidSlave);
        // Out with the master: the nominal lateral distance to it is kept.
        assert!(close(plan.offset, at + shift), "{}", plan.offset);
        // The master not stepping aside, the left slave is not in the way.
        let plan = plan_slave(&p, &slave_at(1, at, &layout, DVec2::ZERO, &seen));
        assert_eq!(plan.mode, Mode::Formation);
        // The right slave holds its line and packs right, away from both.
        let at = nominal[2];
        let seen = seen_from(at, &[(o, R_OBS)]);
        let plan = plan_slave(&p, &slave_at(2, at, &layout, shift, &seen));
        let k = R_OBS + p.margin_m + p.robot_radius_m;
        assert!(
            close(plan.offset, DVec2::new(-0.8, o.y - k)),
            "{}",
            plan.offset
        );
    }

    #[test]
    fn a_slave_continues_a_queue_but_never_starts_one() {
        let p = params();
        let nominal = triangle();
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let at = nominal[1];
        let y = 0.85 / 2.0 + R_OBS;
        let seen = seen_from(
            at,
            &[(DVec2::new(1.0, y), R_OBS), (DVec2::new(1.0, -y), R_OBS)],
        );
        let mut planner = SlavePlanner::default();
        let mut inputs = slave_at(1, at, &layout, DVec2::ZERO, &seen);
        assert_ne!(planner.plan(&p, &inputs).mode, Mode::Queue);
        inputs.leader_mode = Mode::Queue;
        assert_eq!(planner.plan(&p, &inputs).mode, Mode::Queue);
        // The master has lost sight of the gap: the slave sees it and keeps
        // to the file.
        inputs.leader_mode = Mode::Formation;
        assert_eq!(planner.plan(&p, &inputs).mode, Mode::Queue);
        // Two obstacles on the same side of the master's course are no gap
        // of the formation's, even if they straddle this slave's line.
        let nominal = vec![DVec2::ZERO, DVec2::new(-0.8, 1.2), DVec2::new(-0.8, -0.6)];
        let layout = FormationLayout::new(&nominal, DVec2::X);
        let at = nominal[1];
        let seen = seen_from(
            at,
            &[(DVec2::new(1.5, 0.4), 0.2), (DVec2::new(1.5, 2.2), 0.2)],
        );
        let mut inputs = slave_at(1, at, &layout, DVec2::ZERO, &seen);
        let mut planner = SlavePlanner::default();
        inputs.leader_mode = Mode::Queue;
        assert_eq!(planner.plan(&p, &inputs).mode, Mode::Queue);
        inputs.leader_mode = Mode::Formation;
        assert_ne!(planner.plan(&p, &inputs).mode, Mode::Queue);
    }

    #[test]
    fn the_master_keeps_its_side_while_the_estimate_crosses_the_course() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let goal = DVec2::new(6.0, 0.0);
        let mut master = MasterPlanner::default();
        let plan_at = |master: &mut MasterPlanner, o: DVec2| {
            master.plan(
                &p,
                DVec2::ZERO,
                DVec2::X,
                goal,
                &layout,
                &[obstacle(o.x, o.y, R_OBS)],
            )
        };
        let left = plan_at(&mut master, DVec2::new(2.0, -0.01));
        assert_eq!(left.mode, Mode::AvoidMaster);
        assert!(left.via.unwrap().y > 0.0);
        assert_eq!(master.side(), Some(DVec2::Y));
        // Just left of the course now: alone, that means right.
        let o = DVec2::new(1.99, 0.03);
        assert!(
            plan_master(&p, DVec2::X, goal, &layout, &[obstacle(o.x, o.y, R_OBS)])
                .via
                .unwrap()
                .y
                < 0.0
        );
        let kept = plan_at(&mut master, o);
        assert!(kept.via.unwrap().y > 0.0, "{:?}", kept.via);
        // A margin over to the left: the right is cheaper by two margins.
        let moved = plan_at(&mut master, DVec2::new(1.98, p.margin_m + 0.01));
        assert!(moved.via.unwrap().y < 0.0);
        assert_eq!(master.side(), Some(DVec2::NEG_Y));
        // And back needs a margin the other way.
        assert!(plan_at(&mut master, DVec2::new(1.97, -0.04)).via.unwrap().y < 0.0);
        // The same side in world axes while the course turns.
        let turned = DVec2::from_angle(0.2);
        let plan = master.plan(
            &p,
            DVec2::ZERO,
            turned,
            turned * 6.0,
            &FormationLayout::new(&triangle(), turned),
            &[ObstacleView {
                center: turned * 1.9,
                radius_m: R_OBS,
            }],
        );
        assert!(Frame::new(turned).unwrap().to_local(plan.via.unwrap()).y < 0.0);
    }

    #[test]
    fn the_master_keeps_an_event_until_the_obstacle_is_clear() {
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let goal = DVec2::new(6.0, 0.0);
        let rho = R_OBS + p.robot_radius_m + p.margin_m;
        let entry = rho - p.margin_m / 2.0;
        let mut master = MasterPlanner::default();
        let mut plan_at = |o: DVec2| {
            master.plan(
                &p,
                DVec2::ZERO,
                DVec2::X,
                goal,
                &layout,
                &[obstacle(o.x, o.y, R_OBS)],
            )
        };
        assert_eq!(plan_at(DVec2::new(1.5, -0.3)).mode, Mode::AvoidMaster);
        // Stepped left: the obstacle is outside the entry band but inside the
        // release band.
        let o = DVec2::new(1.0, -(entry + p.margin_m / 4.0));
        let fresh = plan_master(&p, DVec2::X, goal, &layout, &[obstacle(o.x, o.y, R_OBS)]);
        assert_eq!(fresh.mode, Mode::Formation);
        let kept = plan_at(o);
        assert_eq!(kept.mode, Mode::AvoidMaster);
        // Alongside, outside the margin circle: on along the course, not
        // back to the paper's point beside (or behind) the master.
        for x in [0.5, 0.0, -0.2] {
            assert_eq!(plan_at(DVec2::new(x, -0.7)).mode, Mode::AvoidMaster);
        }
        let o = DVec2::new(-0.2, -0.7);
        assert!(o.length() > rho);
        let along = plan_at(o);
        let via = along.via.unwrap();
        assert!(via.x > 0.5, "{via}");
        assert!(segment_distance(DVec2::ZERO, via, o) >= R_OBS + p.robot_radius_m);
        // Kept one robot radius further behind than the entry window.
        let rear = R_OBS + p.robot_radius_m;
        assert_eq!(plan_at(DVec2::new(-0.6, -0.7)).mode, Mode::AvoidMaster);
        assert_eq!(
            plan_at(DVec2::new(-rear - 0.01, -0.7)).mode,
            Mode::AvoidMaster
        );
        assert_eq!(
            plan_at(DVec2::new(-rear - p.robot_radius_m - 0.01, -0.7)).mode,
            Mode::Formation
        );
        assert_eq!(master.side(), None);
    }

    #[test]
    fn a_passable_pair_does_not_take_over_a_detour() {
        // An obstacle just left of the course and, far to the right, a second
        // one abreast of it: a passable gap, which alone reads as `Pass` (its
        // near member shadows the formation). Once the master is stepping
        // round the near one, the far one changes nothing.
        let p = params();
        let layout = FormationLayout::new(&triangle(), DVec2::X);
        let goal = DVec2::new(6.0, 0.0);
        let near = obstacle(1.5, 0.2, R_OBS);
        let far = obstacle(1.5, -2.6, R_OBS);
        let both = [near, far];
        assert_eq!(
            plan_master(&p, DVec2::X, goal, &layout, &both).mode,
            Mode::Pass
        );
        let mut master = MasterPlanner::default();
        let alone = master.plan(&p, DVec2::ZERO, DVec2::X, goal, &layout, &[near]);
        assert_eq!(alone.mode, Mode::AvoidMaster);
        let plan = master.plan(&p, DVec2::ZERO, DVec2::X, goal, &layout, &both);
        assert_eq!(plan, alone);
        // A narrow pair still does: its second member matters.
        let close_by = obstacle(1.5, -1.4, R_OBS);
        let plan = master.plan(&p, DVec2::ZERO, DVec2::X, goal, &layout, &[near, close_by]);
        assert_eq!(plan.mode, Mode::Queue);
        assert_eq!(master.side(), None);
    }

    #[test]
    fn squeezed_rows_fit_the_corridor() {
        let p = params();
        let (r, s) = (p.robot_radius_m, p.spacing_m);
        let nominal = [
            DVec2::ZERO,
            DVec2::new(0.0, 0.9),
            DVec2::new(0.0, -1.2),
            DVec2::new(-0.8, -0.9),
            DVec2::new(-0.8, 0.1),
            DVec2::new(-0.8, 1.4),
            DVec2::new(-1.6, 1.5),
        ];
        let course = DVec2::new(0.6, -0.8);
        let frame = Frame::new(course).unwrap();
        let world: Vec<DVec2> = nominal.iter().map(|&q| frame.to_world(q)).collect();
        let layout = FormationLayout::new(&world, course);
        let half_width = 1.1;
        let b = half_width - r;
        for row in layout.rows(r) {
            let mut ys: Vec<f64> = row
                .iter()
                .map(|&id| squeezed_lateral(&p, &layout, id, half_width).expect("fits"))
                .collect();
            ys.sort_by(f64::total_cmp);
            assert!(ys.iter().all(|y| y.abs() <= b + 1e-9), "{ys:?}");
            assert!(ys.windows(2).all(|w| w[1] - w[0] >= s - 1e-9), "{ys:?}");
        }
        assert!(squeezed_lateral(&p, &layout, 0, half_width) == Some(0.0));
        // The offsets chain back to the squeezed positions.
        let offset_in = |id: usize, leader: usize, half_width: f64| {
            plan_slave(
                &p,
                &SlaveInputs {
                    id,
                    leader_id: leader,
                    leader_rel: world[leader] - world[id],
                    course,
                    nominal_offset: world[id] - world[leader],
                    layout: &layout,
                    leader_mode: Mode::Squeeze,
                    corridor_half_width_m: half_width,
                    leader_shift: DVec2::ZERO,
                    obstacles: &[],
                },
            )
        };
        let offset = |id: usize, leader: usize| offset_in(id, leader, half_width);
        let plan = offset(6, 5);
        assert_eq!(plan.mode, Mode::Squeeze);
        let six = offset(5, 0).offset + plan.offset;
        let q = frame.to_local(six);
        assert!((q.x - -1.6).abs() < 1e-9);
        assert!((q.y - squeezed_lateral(&p, &layout, 6, half_width).unwrap()).abs() < 1e-9);
        // Too narrow for the front row: ignored.
        assert_eq!(squeezed_lateral(&p, &layout, 1, 0.5), None);
        assert_eq!(offset_in(1, 0, 0.5).mode, Mode::Formation);
    }

    #[test]
    fn queue_offsets_of_a_depth_two_tree_form_one_file() {
        let p = params();
        // 0 leads 1 and 2; 1 leads 3; 2 leads 4.
        let nominal = [
            DVec2::ZERO,
            DVec2::new(-0.8, 0.6),
            DVec2::new(-0.8, -0.6),
            DVec2::new(-1.6, 1.2),
            DVec2::new(-1.6, -1.2),
        ];
        let leaders = [0, 0, 0, 1, 2];
        let course = DVec2::new(0.0, 1.0);
        let frame = Frame::new(course).unwrap();
        let world: Vec<DVec2> = nominal.iter().map(|&q| frame.to_world(q)).collect();
        let layout = FormationLayout::new(&world, course);
        let plan_at = |id: usize, at: &[DVec2]| {
            let leader = leaders[id];
            plan_slave(
                &p,
                &SlaveInputs {
                    id,
                    leader_id: leader,
                    leader_rel: at[leader] - at[id],
                    course,
                    nominal_offset: world[id] - world[leader],
                    layout: &layout,
                    leader_mode: Mode::Queue,
                    corridor_half_width_m: 0.0,
                    leader_shift: DVec2::ZERO,
                    obstacles: &[],
                },
            )
        };
        let rank = |id: usize| layout.queue_rank(id) as f64;
        // Still in the formation: the longitudinal parts are already the
        // file's; a slave well ahead of its station holds its lateral offset.
        for id in 1..5 {
            let plan = plan_at(id, &world);
            assert_eq!(plan.mode, Mode::Queue);
            let leader = leaders[id];
            let local = frame.to_local(plan.offset);
            let station = -p.spacing_m * (rank(id) - rank(leader));
            assert!((local.x - station).abs() < 1e-9, "{id}: {local}");
            let here = frame.to_local(world[id] - world[leader]);
            if here.x - station >= p.spacing_m - 2.0 * p.robot_radius_m {
                assert!((local.y - here.y).abs() < 1e-9, "{id}: {local}");
            }
        }
        // At the stations: exactly the file.
        let file: Vec<DVec2> = (0..5).map(|id| -course * p.spacing_m * rank(id)).collect();
        let mut position = [DVec2::ZERO; 5];
        for id in 1..5 {
            let plan = plan_at(id, &file);
            assert_eq!(plan.mode, Mode::Queue);
            position[id] = position[leaders[id]] + plan.offset;
        }
        let mut steps: Vec<usize> = Vec::new();
        for (id, q) in position.iter().enumerate() {
            let local = frame.to_local(*q);
            assert!(local.y.abs() < 1e-12, "off the file: {id} {local}");
            let k = -local.x / p.spacing_m;
            assert!((k - k.round()).abs() < 1e-9);
            assert_eq!(k.round() as usize, layout.queue_rank(id));
            steps.push(k.round() as usize);
        }
        steps.sort_unstable();
        assert_eq!(steps, vec![0, 1, 2, 3, 4]);
        // Front first, then right (lateral ascending) first.
        assert_eq!(layout.queue_rank(2), 1);
        assert_eq!(layout.queue_rank(1), 2);
        assert_eq!(layout.queue_rank(4), 3);
    }

    proptest! {
        #[test]
        fn queue_rank_is_a_deterministic_total_order(
            points in prop::collection::vec((-3.0..3.0f64, -3.0..3.0f64), 0..10),
            master in 0usize..10,
            angle in -3.2..3.2f64,
        ) {
            let mut nominal: Vec<DVec2> = points.iter().map(|&(x, y)| DVec2::new(x, y)).collect();
            if !nominal.is_empty() {
                let m = master % nominal.len();
                nominal[m] = DVec2::ZERO;
            }
            let course = DVec2::from_angle(angle);
            let a = FormationLayout::new(&nominal, course);
            let b = FormationLayout::new(&nominal, course);
            let ranks: Vec<usize> = (0..nominal.len()).map(|i| a.queue_rank(i)).collect();
            let again: Vec<usize> = (0..nominal.len()).map(|i| b.queue_rank(i)).collect();
            prop_assert_eq!(&ranks, &again);
            let mut sorted = ranks.clone();
            sorted.sort_unstable();
            prop_assert_eq!(sorted, (0..nominal.len()).collect::<Vec<_>>());
            if !nominal.is_empty() {
                prop_assert_eq!(a.queue_rank(a.master()), 0);
            }
            // Front first.
            for i in 0..nominal.len() {
                for j in 0..nominal.len() {
                    let (qi, qj) = (a.coords(i).unwrap(), a.coords(j).unwrap());
                    if i != a.master() && j != a.master() && qi.x > qj.x + 1e-5 {
                        prop_assert!(ranks[i] < ranks[j]);
                    }
                }
            }
        }

        #[test]
        fn pack_row_clears_keeps_spacing_and_ignores_order(
            start in -2.0..2.0f64,
            gaps in prop::collection::vec(0.0..1.0f64, 1..7),
            lo in -1.5..1.5f64,
            width in 0.01..1.5f64,
            up in any::<bool>(),
            shuffle in Just((0..7usize).collect::<Vec<_>>()).prop_shuffle(),
        ) {
            let (r, s) = (0.32, 0.69);
            let hi = lo + width;
            let away = if up { 1.0 } else { -1.0 };
            // A row already at the spacing.
            let mut ys = vec![start];
            for g in &gaps[1..] {
                let next = ys[ys.len() - 1] + s + g;
                ys.push(next);
            }
            let out = pack_row(&ys, lo, hi, r, s, away);
            prop_assert_eq!(out.len(), ys.len());
            let hit = |y: f64| y - r < hi && y + r > lo;
            for (&y, &x) in ys.iter().zip(&out) {
                // Clear of the blocked interval.
                prop_assert!(x + r <= lo + 1e-9 || x - r >= hi - 1e-9, "{} → {}", y, x);
                if !hit(y) && (y - (lo + hi) / 2.0) * away < 0.0 {
                    // Clear on the far side: unmoved.
                    prop_assert_eq!(x, y);
                } else {
                    // Only ever outward, toward `away`.
                    prop_assert!((x - y) * away >= -1e-12);
                }
            }
            let mut sorted = out.clone();
            sorted.sort_by(f64::total_cmp);
            for w in sorted.windows(2) {
                prop_assert!(w[1] - w[0] >= s - 1e-9, "{:?}", sorted);
            }
            // Nothing hit, nothing moves.
            if !ys.iter().any(|&y| hit(y)) {
                prop_assert_eq!(&out, &ys);
            }
            // Permuting the input permutes the output.
            let perm: Vec<usize> = shuffle.into_iter().filter(|&i| i < ys.len()).collect();
            let permuted: Vec<f64> = perm.iter().map(|&i| ys[i]).collect();
            let out_permuted = pack_row(&permuted, lo, hi, r, s, away);
            let expected: Vec<f64> = perm.iter().map(|&i| out[i]).collect();
            prop_assert_eq!(out_permuted, expected);
        }

        #[test]
        fn detour_segment_never_cuts_the_inflated_circle(
            x in -0.6..2.2f64,
            y in -0.69..0.69f64,
            radius in 0.05..0.6f64,
        ) {
            let p = params();
            let layout = FormationLayout::new(&[DVec2::ZERO], DVec2::X);
            let o = obstacle(x, y, radius);
            let plan = plan_master(&p, DVec2::X, DVec2::new(10.0, 0.0), &layout, &[o]);
            let inflated = radius + p.robot_radius_m;
            if threatens(&p, DVec2::X, &o) {
                prop_assert_eq!(plan.mode, Mode::AvoidMaster);
                let via = plan.via.unwrap();
                prop_assert!(via.is_finite());
                if o.center.length() > inflated + p.margin_m {
                    prop_assert!(segment_distance(DVec2::ZERO, via, o.center) >= inflated - 1e-9);
                } else {
                    prop_assert!((via - o.center).length() > o.center.length());
                }
            } else {
                prop_assert_eq!(plan.mode, Mode::Formation);
            }
        }
    }

    /// A closed-loop run: single integrators, speed-saturated proportional
    /// control toward the master's via or goal and each slave's leader +
    /// offset; every robot sees the circles within the camera range (a disc).
    struct Case {
        nominal: Vec<DVec2>,
        leaders: Vec<usize>,
        obstacles: Vec<(DVec2, f64)>,
        goal: DVec2,
    }

    #[derive(Debug)]
    struct Outcome {
        master_modes: Vec<Mode>,
        slave_modes: Vec<Mode>,
        /// Smallest gap between a robot circle and an obstacle circle.
        min_clearance: f64,
        /// Smallest gap between two robot circles.
        min_separation: f64,
        reached: bool,
    }

    fn simulate(case: &Case) -> Outcome {
        let p = params();
        let (dt, gain, v_master, v_slave) = (0.05, 2.0, 0.3, 0.6);
        let n = case.nominal.len();
        let mut pos = case.nominal.clone();
        let mut vel = vec![DVec2::ZERO; n];
        let mut modes = vec![Mode::Formation; n];
        let mut corridors = vec![0.0; n];
        let mut master = MasterPlanner::default();
        let mut slaves = vec![SlavePlanner::default(); n];
        // Strategy 2 as the controller does it: from the first step aside,
        // the master broadcasts how far it is off the course line it left
        // and that line's course; its followers subtract the step.
        let mut anchor: Option<(DVec2, DVec2)> = None;
        let mut shift = DVec2::ZERO;
        let mut outcome = Outcome {
            master_modes: Vec::new(),
            slave_modes: Vec::new(),
            min_clearance: f64::INFINITY,
            min_separation: f64::INFINITY,
            reached: false,
        };
        let saturate = |v: DVec2, max: f64| {
            if v.length() > max {
                v * (max / v.length())
            } else {
                v
            }
        };
        for _ in 0..2400 {
            let to_goal = case.goal - pos[0];
            let settled = (1..n).all(|i| (pos[i] - pos[0] - case.nominal[i]).length() < 0.05);
            if to_goal.length() < 0.05 && settled {
                outcome.reached = true;
                break;
            }
            let course = to_goal.try_normalize().unwrap_or(DVec2::X);
            let layout = FormationLayout::new(&case.nominal, course);
            let sensed = |at: DVec2| -> Vec<ObstacleView> {
                case.obstacles
                    .iter()
                    .filter(|(c, radius)| (*c - at).length() - radius <= p.lookahead_m)
                    .map(|&(c, radius)| ObstacleView {
                        center: c - at,
                        radius_m: radius,
                    })
                    .collect()
            };
            let mut target = vec![DVec2::ZERO; n];
            let mut next_modes = modes.clone();
            let mut next_corridors = corridors.clone();
            let plan = master.plan(&p, pos[0], course, to_goal, &layout, &sensed(pos[0]));
            target[0] = plan.via.unwrap_or(to_goal);
            next_modes[0] = plan.mode;
            next_corridors[0] = plan.corridor_half_width_m;
            if plan.mode == Mode::AvoidMaster && anchor.is_none() {
                anchor = Some((pos[0], course));
            }
            let line_course = anchor.map_or(course, |a| a.1);
            let line_layout = FormationLayout::new(&case.nominal, line_course);
            for i in 1..n {
                let l = case.leaders[i];
                let leader_course = if l == 0 {
                    line_course
                } else if vel[l].length() > 1e-3 {
                    vel[l].normalize()
                } else {
                    course
                };
                let leader_shift = if l == 0 { shift } else { DVec2::ZERO };
                let obstacles = sensed(pos[i]);
                let sp = slaves[i].plan(
                    &p,
                    &SlaveInputs {
                        id: i,
                        leader_id: l,
                        leader_rel: pos[l] - leader_shift - pos[i],
                        course: leader_course,
                        nominal_offset: case.nominal[i] - case.nominal[l],
                        layout: if l == 0 { &line_layout } else { &layout },
                        leader_mode: modes[l],
                        corridor_half_width_m: corridors[l],
                        leader_shift,
                        obstacles: &obstacles,
                    },
                );
                next_modes[i] = sp.mode;
                next_corridors[i] = if sp.mode == Mode::Squeeze {
                    corridors[l]
                } else {
                    0.0
                };
                target[i] = pos[l] - leader_shift + sp.offset - pos[i];
            }
            modes = next_modes;
            corridors = next_corridors;
            for i in 0..n {
                let max = if i == 0 { v_master } else { v_slave };
                vel[i] = saturate(target[i] * gain, max);
                pos[i] += vel[i] * dt;
            }
            if let Some((a, c)) = anchor {
                let d = pos[0] - a;
                shift = d - c * d.dot(c);
            }
            let r = p.robot_radius_m;
            for i in 0..n {
                for &(c, radius) in &case.obstacles {
                    outcome.min_clearance = outcome
                        .min_clearance
                        .min((pos[i] - c).length() - radius - r);
                }
                for j in i + 1..n {
                    outcome.min_separation = outcome
                        .min_separation
                        .min((pos[i] - pos[j]).length() - 2.0 * r);
                }
            }
            outcome.master_modes.push(modes[0]);
            outcome.slave_modes.extend_from_slice(&modes[1..]);
        }
        outcome
    }

    /// Modes in order of first appearance.
    fn distinct(modes: &[Mode]) -> Vec<Mode> {
        let mut seen = Vec::new();
        for &m in modes {
            if !seen.contains(&m) {
                seen.push(m);
            }
        }
        seen
    }

    fn assert_safe(name: &str, outcome: &Outcome) {
        assert!(outcome.reached, "{name}: goal not reached");
        assert!(
            outcome.min_clearance > 0.0,
            "{name}: clearance {}",
            outcome.min_clearance
        );
        assert!(
            outcome.min_separation > 0.0,
            "{name}: separation {}",
            outcome.min_separation
        );
    }

    fn triangle_case(obstacles: Vec<(DVec2, f64)>) -> Case {
        Case {
            nominal: triangle(),
            leaders: vec![0, 0, 0],
            obstacles,
            goal: DVec2::new(7.0, 0.0),
        }
    }

    #[test]
    fn closed_loop_obstacle_on_the_master_course() {
        let outcome = simulate(&triangle_case(vec![(DVec2::new(3.5, 0.0), R_OBS)]));
        assert_safe("triangle", &outcome);
        assert!(outcome.master_modes.contains(&Mode::AvoidMaster));
        // A line, depth 2: 0 → 1 → 2.
        let line = Case {
            nominal: vec![DVec2::ZERO, DVec2::new(-0.8, 0.0), DVec2::new(-1.6, 0.0)],
            leaders: vec![0, 0, 1],
            obstacles: vec![(DVec2::new(3.5, 0.0), R_OBS)],
            goal: DVec2::new(7.0, 0.0),
        };
        let outcome = simulate(&line);
        assert_safe("line", &outcome);
        assert!(outcome.master_modes.contains(&Mode::AvoidMaster));
    }

    /// How many times the mode changes in `modes`.
    fn changes(modes: impl IntoIterator<Item = Mode>) -> usize {
        let mut count = 0;
        let mut last = Mode::Formation;
        for m in modes {
            if m != last {
                count += 1;
                last = m;
            }
        }
        count
    }

    #[test]
    fn closed_loop_obstacle_between_the_slaves_near_the_master_course() {
        // The paper's Test 3: one obstacle somewhere near the master's
        // course, between the slaves. The master steps aside (strategy 2),
        // the slaves open up around the obstacle (strategy 1), each agent
        // takes the event up once and drops it once.
        for lateral in [-0.25, -0.1, -0.02, 0.0, 0.03, 0.12, 0.25] {
            let outcome = simulate(&triangle_case(vec![(DVec2::new(3.5, lateral), R_OBS)]));
            assert_safe(&format!("lateral {lateral}"), &outcome);
            assert!(
                outcome.master_modes.contains(&Mode::AvoidMaster),
                "{lateral}"
            );
            assert!(outcome.slave_modes.contains(&Mode::AvoidSlave), "{lateral}");
            assert!(
                changes(outcome.master_modes.iter().copied()) <= 2,
                "{lateral}"
            );
            for slave in 0..2 {
                let own = outcome.slave_modes.iter().skip(slave).step_by(2).copied();
                assert!(changes(own) <= 2, "{lateral}: slave {}", slave + 1);
            }
        }
    }

    #[test]
    fn closed_loop_obstacle_on_a_slave_course() {
        let outcome = simulate(&triangle_case(vec![(DVec2::new(3.5, -0.75), R_OBS)]));
        assert_safe("slave", &outcome);
        assert!(!outcome.master_modes.contains(&Mode::AvoidMaster));
        assert!(outcome.slave_modes.contains(&Mode::AvoidSlave));
    }

    #[test]
    fn closed_loop_facing_pairs_pass_squeeze_and_queue() {
        // (gap, its centre's lateral offset, expected mode): a wide gap is an
        // event only when off centre (centred, the formation clears it).
        for (gap, centre, mode) in [
            (2.1, 0.3, Mode::Pass),
            (1.6, 0.0, Mode::Squeeze),
            (0.85, 0.0, Mode::Queue),
        ] {
            let y = gap / 2.0 + R_OBS;
            let case = triangle_case(vec![
                (DVec2::new(3.5, centre + y), R_OBS),
                (DVec2::new(3.5, centre - y), R_OBS),
            ]);
            let outcome = simulate(&case);
            assert_safe(mode.name(), &outcome);
            assert!(
                outcome.master_modes.contains(&mode),
                "{gap}: {:?}",
                distinct(&outcome.master_modes)
            );
            for other in [Mode::Pass, Mode::Squeeze, Mode::Queue, Mode::AvoidMaster] {
                if other != mode {
                    assert!(!outcome.master_modes.contains(&other), "{gap}: {other:?}");
                }
            }
            if mode != Mode::Pass {
                assert!(outcome.slave_modes.contains(&mode));
            }
        }
    }
}
