//! The safety layer under every agent's command: the formation planner
//! proposes a velocity, this filter disposes. It changes the nominal command
//! as little as possible (least squares) so that every known obstacle and
//! every robot nearby stays outside own radius + their radius + margin.
//!
//! **The plant's lag.** A set point is a velocity demand through a lagged
//! plant, not a velocity: the vehicle's velocity follows it as a first-order
//! lag `v̇ = (g·u − v)/τ` (fitted to the plant model's step response; see
//! `plant_sim::world::AxisModel::velocity_lag`). So the barrier is not the
//! gap but the gap left after braking: with `s` the closing speed along the
//! line of centres and the whole command budget `U` spent braking, the robot
//! closes a further
//!
//! `B(s) = τ·a·φ(1 + s/a)`, `φ(x) = x − 1 − ln x`, `a = g·U + w_n`
//!
//! (`w_n` the other's speed away from us) before it stops closing. The
//! barrier is `h = gap − B(s)`. A command is judged held over a look-ahead
//! `T` (0.25 s): under the lag model `h(T) ≥ (1 − γ)·h(now)`, `γ = T/1 s`,
//! which keeps `h ≥ 0`, hence no contact, as long as it is feasible, and
//! braking is feasible while `h ≥ 0`. (One tick is too short a look-ahead:
//! the velocity moves 0.5 % of the way in one, so the bound swings with every
//! ripple of the measured velocity and the filter chatters.) `h(T)` falls
//! as the command's component towards the other grows, so each constraint
//! is one half-plane `n·u ≤ b`, `b` found by bisection.
//!
//! **The solve** is the exact minimum of `|u − u_nominal|²` over those
//! half-planes and the speed disc `|u| ≤ U`: an incremental 2-D solve (each
//! violated constraint moves the optimum onto its line, a 1-D problem over
//! the earlier ones), allocation-free, deterministic. If the constraints
//! cannot all hold (boxed in), the command that violates the worst one
//! least, among fixed directions at full braking speed and standing still,
//! is taken.
//!
//! **No deadlock.** Two robots meeting head-on would each stop: a robot's
//! nominal command pushing straight into another robot is turned a little to
//! its right (both turn right, so they pass left side to left side: a
//! deterministic tie-break). Static obstacles get no such push: a slot that
//! lies behind an obstacle is held at the nearest safe point, not orbited.
//!
//! Each robot takes full responsibility for every pair (assuming the other
//! keeps its velocity), so a dead or misbehaving neighbour is avoided too.
//! Between the master and a slave the way is not shared ([`Way`]): the
//! master has the right of way and the slave gives way.
//!
//! Pure: no IPC, no clock; `dt` is a parameter.

use glam::DVec2;

/// Most constraints considered in one tick (nearest first beyond that).
pub const MAX_CONSTRAINTS: usize = 48;

/// How long a command is judged held for (s).
const LOOK_AHEAD_S: f64 = 0.25;

/// Directions tried when the constraints cannot all be met.
const FALLBACK_DIRECTIONS: usize = 72;

/// How the vehicle's velocity follows its set point, and its limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyParams {
    /// Own physical radius.
    pub radius_m: f64,
    /// Kept free beyond touching.
    pub margin_m: f64,
    /// The command budget (the vehicle saturates beyond it).
    pub max_speed_mps: f64,
    /// First-order velocity lag: time constant, and the gain from set point
    /// to velocity (largest over the axes: the fastest it may close in).
    pub tau_s: f64,
    pub gain_max: f64,
    /// Smallest gain over the axes: the weakest it may brake.
    pub gain_min: f64,
    pub dt_s: f64,
    /// Time scale over which the barrier may be used up (γ = dt / this).
    pub horizon_s: f64,
}

/// Something to keep clear of, relative to the robot (world axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    /// Its centre minus own position.
    pub center_m: DVec2,
    pub radius_m: f64,
    /// Its velocity (absolute, world axes).
    pub velocity_mps: DVec2,
    /// A robot (gets the right-hand tie-break) or an obstacle.
    pub robot: bool,
    /// Between two robots, who gives way (obstacles: [`Way::Shared`]).
    pub way: Way,
}

/// Who gives way between this robot and another.
///
/// Shared, each robot takes the whole pair, assuming the other keeps its
/// velocity. That pushed a master near its goal about by its own slaves
/// closing up, and it never got there (generated seeds 10005, 10172,
/// 10442). So the master has the right of way over its slaves: it does not
/// flee one closing on it, only keeps its own motion from closing on it,
/// banking on its speed away ([`Way::Ours`]); the slave gives way, and does
/// not bank on the master moving away from it, since the master may stop
/// or turn at any moment ([`Way::Theirs`], as for a moving obstacle).
/// Banking on each other's speed away, a sliding master turned into a slave
/// pulling away from it (independent seed 28: −1 mm).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Way {
    /// Each takes the whole pair (any robot not known to give way: a
    /// user's program, a dead or late agent; two slaves).
    #[default]
    Shared,
    /// We have the right of way: the other, a live built-in agent, gives
    /// way; its speed closing on us is not fled.
    Ours,
    /// The other has the right of way: its speed away is not banked on.
    Theirs,
}

/// One constraint `n·u ≤ b` on the command.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct HalfPlane {
    n: DVec2,
    b: f64,
}

/// What the filter made of one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    pub velocity_mps: DVec2,
    /// |filtered − nominal|.
    pub correction_mps: f64,
    /// False when no command met every constraint (the least-bad was taken).
    pub feasible: bool,
}

/// `φ(x) = x − 1 − ln x`: braking distance over `τ·a` at closing ratio `x`.
fn phi(x: f64) -> f64 {
    x - 1.0 - x.ln()
}

/// The braking distance at closing speed `s` (see the module text).
fn braking_m(p: &SafetyParams, s: f64, a: f64) -> f64 {
    if s <= 0.0 {
        0.0
    } else {
        p.tau_s * a * phi(1.0 + s / a)
    }
}

/// The velocity filter of one agent.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyFilter {
    p: SafetyParams,
    /// The look-ahead over which a command is judged, held (s), and the
    /// share of (g·u − v) the velocity moves in it, 1 − e^(−T/τ). A tick
    /// alone is too short: the velocity moves 0.5 % of the way in one, so
    /// the bound on the command swings with every ripple of the measured
    /// velocity and the filter chatters between braking and letting go.
    look_s: f64,
    beta_look: f64,
    planes: [HalfPlane; MAX_CONSTRAINTS],
    /// Which plane came from an obstacle (not a robot).
    obstacle: [bool; MAX_CONSTRAINTS],
    len: usize,
    /// Slide along an obstacle that blocks the command (see [`Self::sliding`]).
    slide: bool,
    /// The way the slide turns the nominal (+1 left, counter-clockwise; −1
    /// right; 0 none): kept while the slide lasts, so that a nominal wobbling about
    /// the obstacle's centre line does not turn the robot back and forth.
    side: f64,
    /// The side asked for by [`Self::slide_side`] (0: the nominal's lean).
    prefer: f64,
    /// How long nothing has blocked the nominal (s).
    clear_s: f64,
    /// Own velocity, smoothed (see [`Self::smoothed`]).
    v_smooth: Option<DVec2>,
    /// The slide's last turn from the nominal (rad), while sliding.
    last_turn: Option<f64>,
}

/// A filtered command slower than this share of the nominal's speed, held
/// back by an obstacle, is a robot pressed against it: the slide takes over.
const SLIDE_BELOW: f64 = 0.5;

/// A way this close to the nominal at a quarter of its speed means the way
/// on is open, if tight: no slide (rad).
const OPEN_AHEAD_RAD: f64 = 0.35;

/// How fast a slide's way may turn back towards the nominal (rad/s).
const RETURN_RADPS: f64 = 3.0;

/// Time constant of the own-velocity low-pass the barriers are built on (s).
const SMOOTHING_S: f64 = 0.1;

/// How long nothing must block the nominal before a slide's way is given
/// up (s).
const RELEASE_S: f64 = 1.0;

impl SafetyFilter {
    pub fn new(p: SafetyParams) -> Self {
        Self {
            p,
            look_s: LOOK_AHEAD_S.max(p.dt_s),
            beta_look: 1.0 - (-LOOK_AHEAD_S.max(p.dt_s) / p.tau_s).exp(),
            planes: [HalfPlane::default(); MAX_CONSTRAINTS],
            obstacle: [false; MAX_CONSTRAINTS],
            len: 0,
            slide: false,
            side: 0.0,
            prefer: 0.0,
            clear_s: 0.0,
            v_smooth: None,
            last_turn: None,
        }
    }

    /// A filter that slides along an obstacle pressing the command to a
    /// crawl, at the nominal speed, instead of creeping along its barrier.
    ///
    /// A least-squares filter keeps only the nominal's component along the
    /// barrier: a robot heading for a point behind an obstacle's centre
    /// crawls round it at a few cm/s, and a goal behind it is not reached
    /// in the run (seen: generated seed 9100, 20 s at 0.02 m/s). For a robot
    /// going somewhere (the master) the slide keeps the nominal's speed
    /// along the barrier, on the side the nominal leans to (right if it
    /// leans to neither: a deterministic tie-break), and keeps that side
    /// until nothing blocks it. A robot holding a slot must not slide: a
    /// slot behind an obstacle is held at the nearest safe point, not
    /// orbited.
    pub fn sliding(mut self) -> Self {
        self.slide = true;
        self
    }

    /// Slide turning this way (+1 left, −1 right) from now on, or (0) the
    /// way that turns the nominal least.
    pub fn slide_side(&mut self, side: f64) {
        if side != self.prefer {
            self.prefer = side;
            self.side = side;
            self.last_turn = None;
        }
    }

    /// Forget the slide under way, and any way asked for.
    pub fn forget_slide(&mut self) {
        self.side = 0.0;
        self.prefer = 0.0;
        self.last_turn = None;
        self.clear_s = 0.0;
    }

    /// An escape is under way: keep the way the slide turns once chosen,
    /// and (`turn_back`) turn the other way from now on.
    pub fn escape(&mut self, turn_back: bool) {
        if self.prefer == 0.0 && self.side != 0.0 {
            self.prefer = self.side;
        }
        if turn_back {
            self.prefer = if self.prefer == 0.0 {
                1.0
            } else {
                -self.prefer
            };
            self.side = self.prefer;
            self.last_turn = None;
        }
    }

    /// The half-plane that keeps `d` clear one tick ahead, or `None` when no
    /// command within the budget could come near breaking it.
    fn constraint(&self, v: DVec2, d: &Disc) -> Option<HalfPlane> {
        let p = &self.p;
        let rho = d.center_m.length();
        // A centre exactly on ours has no direction: take a fixed one.
        let n = if rho > 1e-12 {
            d.center_m / rho
        } else {
            DVec2::X
        };
        let clear = d.radius_m + p.radius_m + p.margin_m;
        let gap = rho - clear;
        let v_n = n.dot(v);
        // An obstacle walking away is not banked on: it may stop or turn
        // back at any moment (a walk that repeats turns back at its end, and
        // a robot following it closely was caught by the turn: generated
        // seed 1053). Nor is a robot with the right of way; one that gives
        // way is not fled (see [`Way`]).
        let w = n.dot(d.velocity_mps);
        let w_n = match (d.robot, d.way) {
            (true, Way::Shared) => w,
            (true, Way::Ours) => w.max(0.0),
            (false, _) | (true, Way::Theirs) => w.min(0.0),
        };
        let s = v_n - w_n;
        // An other closing faster than we can flee leaves only the floor.
        let a = (p.gain_min * p.max_speed_mps + w_n).max(1e-3);
        let u_max = p.max_speed_mps;
        let (tp, bp) = (self.look_s, self.beta_look);
        let gamma = (tp / p.horizon_s).min(1.0);
        // Held at `u` (along n) over the look-ahead, the lag model gives the
        // closing speed then and how far the gap has closed meanwhile.
        let reach = |u: f64| {
            let g = if u >= 0.0 { p.gain_max } else { p.gain_min };
            let s_then = v_n * (1.0 - bp) + bp * g * u - w_n;
            let closed = v_n * p.tau_s * bp + g * u * (tp - p.tau_s * bp) - w_n * tp;
            (s_then, closed)
        };
        // Far from breaking (the common case, decided without a logarithm):
        // h ≤ gap, and B(f) ≤ τ·f²/(2a) since x − 1 − ln x ≤ (x − 1)²/2.
        let (fastest, closed) = reach(u_max);
        let f = fastest.max(0.0);
        if gap > 0.0 && gamma * gap - closed >= p.tau_s * f * f / (2.0 * a) {
            return None;
        }
        let h = gap - braking_m(p, s, a);
        // What is left of the barrier at the look-ahead, held at `u`, over
        // what it may have shrunk to: decreasing in `u`.
        let slack = |u: f64| {
            let (s_then, closed) = reach(u);
            gap - closed - braking_m(p, s_then, a) - (1.0 - gamma) * h
        };
        if slack(u_max) >= 0.0 {
            return None;
        }
        if slack(-u_max) < 0.0 {
            // Not even full braking keeps it: brake as hard as there is.
            return Some(HalfPlane { n, b: -u_max });
        }
        let (mut lo, mut hi) = (-u_max, u_max);
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if slack(mid) >= 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(HalfPlane { n, b: lo })
    }

    /// Filter `nominal` given own velocity `v` (world axes) and what to keep
    /// clear of. Returns `nominal` exactly (bit for bit) when no constraint
    /// is violated by it.
    pub fn filter(&mut self, nominal: DVec2, v: DVec2, discs: &[Disc]) -> Filtered {
        let u_max = self.p.max_speed_mps;
        let nominal = if nominal.is_finite() {
            nominal
        } else {
            DVec2::ZERO
        };
        let v = self.smoothed(v);
        self.len = 0;
        let mut target = nominal;
        for d in discs {
            if self.len == MAX_CONSTRAINTS {
                break;
            }
            if !(d.center_m.is_finite() && d.radius_m.is_finite() && d.velocity_mps.is_finite()) {
                continue;
            }
            if let Some(h) = self.constraint(v, d) {
                let excess = h.n.dot(nominal) - h.b;
                if d.robot && excess > 0.0 {
                    // Head-on with a robot: lean right (deterministic tie-break).
                    let right = DVec2::new(h.n.y, -h.n.x);
                    target += right * excess.min(u_max) * 0.5;
                }
                self.planes[self.len] = h;
                self.obstacle[self.len] = !d.robot;
                self.len += 1;
            }
        }
        let planes = &self.planes[..self.len];
        // The speed limit alone is the vehicle's (it saturates): a command
        // that breaks no barrier is passed on untouched.
        if planes.iter().all(|h| h.n.dot(nominal) <= h.b) {
            self.let_go();
            return Filtered {
                velocity_mps: nominal,
                correction_mps: 0.0,
                feasible: true,
            };
        }
        let (mut u, feasible) = match solve(planes, target, u_max) {
            Some(u) => (u, true),
            None => (
                least_violating(planes, &self.obstacle[..self.len], u_max),
                false,
            ),
        };
        if feasible
            && self.slide
            && let Some(slid) = self.slid(nominal, u)
        {
            u = slid;
        }
        Filtered {
            velocity_mps: u,
            correction_mps: (u - nominal).length(),
            feasible,
        }
    }

    /// Own velocity through a low-pass of [`SMOOTHING_S`]. Close to a
    /// barrier its bound moves about 20 times as much as the velocity along
    /// it (the lag model lets a command move the velocity only a little in
    /// the look-ahead), and the plants' velocity has a fast part that
    /// follows each set point within a tick. Unsmoothed, that closes a loop:
    /// a command flips the velocity by 0.01 m/s, which flips the bound,
    /// which flips the command, tick by tick (independent seed 251, a
    /// master shaking in place at ±0.2 m/s for 40 s). The smoothing lags a
    /// real change by about the acceleration times 0.1 s, and that is not
    /// free: two slaves turning together in single file came within 6 mm
    /// (generated seed 10133; 0.045 m unsmoothed). It is kept because the
    /// 1000 fresh generated seeds fly better with it (1000/1000, closest
    /// pair 0.006 m) than without (999/1000, closest pair 0.000 m).
    fn smoothed(&mut self, v: DVec2) -> DVec2 {
        if !v.is_finite() {
            return self.v_smooth.unwrap_or(DVec2::ZERO);
        }
        let a = self.p.dt_s / (self.p.dt_s + SMOOTHING_S);
        let s = match self.v_smooth {
            Some(s) => s + (v - s) * a,
            None => v,
        };
        self.v_smooth = Some(s);
        s
    }

    /// Nothing blocks the nominal this tick: the slide's way is given up
    /// once nothing has blocked it for [`RELEASE_S`]. Along a wall of
    /// several circles (a polygon seen by the ring) the nominal is free for
    /// a tick or two between them; choosing afresh each time, the robot
    /// went back and forth along the wall (independent seed 251).
    fn let_go(&mut self) {
        self.clear_s += self.p.dt_s;
        if self.clear_s >= RELEASE_S {
            self.side = 0.0;
            self.last_turn = None;
        }
    }

    /// The slide (see [`Self::sliding`]) when an obstacle holds `u` to a
    /// crawl: the nominal's speed, turned one way until every barrier lets
    /// it through ([`free_turn`]), made safe by the same solve. `None`
    /// leaves `u` as it is.
    fn slid(&mut self, nominal: DVec2, u: DVec2) -> Option<DVec2> {
        let planes = &self.planes[..self.len];
        let speed = nominal.length().min(self.p.max_speed_mps);
        let blocked = planes
            .iter()
            .zip(&self.obstacle[..self.len])
            .any(|(h, &obstacle)| obstacle && h.n.dot(nominal) > h.b);
        if !blocked {
            self.let_go();
            return None;
        }
        self.clear_s = 0.0;
        // Once sliding, slide while blocked: in a nook the plain solve's
        // speed swings about the threshold with every ripple of the measured
        // velocity, and a slide taken on every other tick only shakes the
        // robot in place (generated seed 10097: ±0.2 m/s tick by tick).
        let sliding = self.side != 0.0;
        if !sliding && u.length() >= SLIDE_BELOW * speed {
            return None;
        }
        let heading = nominal.try_normalize()?;
        // Slow is not blocked: where a quarter of the speed finds a way
        // within OPEN_AHEAD_RAD of the nominal, the way on is open, only
        // tight (a gap single file can pass), and the robot creeps on
        // through it; sliding off along a wall of it there, the queue
        // scenario's master wandered 30 s before the gap.
        if !sliding
            && [1.0, -1.0].into_iter().any(|side| {
                free_turn(planes, heading, 0.25 * speed, side, 0.0)
                    .is_some_and(|t| t < OPEN_AHEAD_RAD)
            })
        {
            return None;
        }
        if self.side == 0.0 && self.prefer != 0.0 {
            self.side = self.prefer;
        } else if self.side == 0.0 {
            // The side that turns the nominal less; right on a tie.
            let left = free_turn(planes, heading, speed, 1.0, 0.0);
            let right = free_turn(planes, heading, speed, -1.0, 0.0);
            self.side = match (left, right) {
                (Some(l), Some(r)) if l < r - 1e-9 => 1.0,
                (Some(_), None) => 1.0,
                _ => -1.0,
            };
        }
        // No way free at the planner's speed (pressed close, every barrier
        // tight): the first free way at half or a quarter of it. Without,
        // the plain solve took every other tick and the robot shook in
        // place (independent seed 251).
        // The search starts where the last tick's way was, turned back
        // towards the nominal by at most RETURN_RADPS·dt: where the free
        // ways are two windows, one closing and opening with every ripple
        // of a barrier, the way found first jumped between them and the
        // robot stood still (independent seed 251); kept continuous, it
        // follows the wall it is on, and comes back to the nominal once
        // the wall ends.
        let from = self
            .last_turn
            .map_or(0.0, |t| (t - RETURN_RADPS * self.p.dt_s).max(0.0));
        let (turn, speed) = [1.0, 0.5, 0.25].into_iter().find_map(|k| {
            free_turn(planes, heading, k * speed, self.side, from).map(|t| (t, k * speed))
        })?;
        self.last_turn = Some(turn);
        let along = DVec2::from_angle(self.side * turn).rotate(heading) * speed;
        let slid = solve(planes, along, self.p.max_speed_mps)?;
        // Sliding, the slide's way is kept even when the plain solve is as
        // fast this tick: taking whichever was faster, the robot swung
        // between the two tick by tick as the barrier moved with its
        // velocity (independent seed 251: ±0.2 m/s).
        (sliding || slid.length() > u.length()).then_some(slid)
    }
}

/// The least turn of `heading` towards `side` (+1 counter-clockwise, −1
/// clockwise) that makes `speed` along it meet every constraint, in
/// [0, 2π), or `None` if no direction at that speed does.
///
/// This is the slide's wall-following rule: turn from the way you want to
/// go, always the same way, until the way is free. Sliding along one
/// obstacle's tangent is not enough among several: in the nook between two
/// obstacles the most-blocking one changes from tick to tick, its tangent
/// swings from one wall to the other and the robot stands still (generated
/// seeds 10097, 10323). Turning one way past every blocked direction picks
/// one wall and follows it out of the nook. Each constraint blocks the arc
/// of directions `|θ − α| < β` (`α` its normal's angle from `heading`,
/// `cos β = b / speed`); the free turn is found by stepping past the arcs,
/// at most once each: allocation-free, exact.
fn free_turn(
    planes: &[HalfPlane],
    heading: DVec2,
    speed: f64,
    side: f64,
    from: f64,
) -> Option<f64> {
    use std::f64::consts::{PI, TAU};
    // A hair inside each arc's edge, so the direction found meets it.
    const EDGE: f64 = 1e-9;
    let arc = |h: &HalfPlane| -> Option<(f64, f64)> {
        let n = h.n.try_normalize()?;
        let c = h.b / (speed * h.n.length());
        if c >= 1.0 {
            return None;
        }
        let alpha = side * heading.perp_dot(n).atan2(heading.dot(n));
        Some((alpha, c.max(-1.0).acos() + EDGE))
    };
    // θ only grows and leaves each arc at its far edge, so it can meet an
    // arc again only after a full turn: at most one move per arc, and one
    // pass more to see that none is met.
    let mut theta = from;
    for _ in 0..=planes.len() {
        let mut moved = false;
        for h in planes {
            let Some((alpha, beta)) = arc(h) else {
                continue;
            };
            if beta >= PI {
                return None;
            }
            // θ − α wrapped into (−π, π].
            let d = (theta - alpha + PI).rem_euclid(TAU) - PI;
            if d.abs() < beta {
                // Past its edge by a hair, so that it is not met again.
                theta += beta - d + EDGE;
                moved = true;
            }
        }
        if theta >= from + TAU {
            return None;
        }
        if !moved {
            return Some(theta.rem_euclid(TAU));
        }
    }
    None
}

/// The point of `{n·u ≤ b for all planes} ∩ {|u| ≤ r}` nearest `target`, or
/// `None` if that set is empty.
fn solve(planes: &[HalfPlane], target: DVec2, r: f64) -> Option<DVec2> {
    const EPS: f64 = 1e-12;
    let mut u = if target.length() > r {
        target * (r / target.length())
    } else {
        target
    };
    for (i, h) in planes.iter().enumerate() {
        if h.n.dot(u) <= h.b + EPS {
            continue;
        }
        // The optimum now lies on line i: p0 + t·dir.
        let dir = DVec2::new(-h.n.y, h.n.x);
        let p0 = h.n * h.b;
        let disc = r * r - h.b * h.b;
        if disc < 0.0 {
            return None;
        }
        let (mut lo, mut hi) = (-disc.sqrt(), disc.sqrt());
        for g in &planes[..i] {
            let denom = g.n.dot(dir);
            let numer = g.b - g.n.dot(p0);
            if denom.abs() < EPS {
                if numer < -EPS {
                    return None;
                }
                continue;
            }
            let t = numer / denom;
            if denom > 0.0 {
                hi = hi.min(t);
            } else {
                lo = lo.max(t);
            }
            if lo > hi + EPS {
                return None;
            }
        }
        let t = dir.dot(target - p0).clamp(lo, hi.max(lo));
        u = p0 + dir * t;
    }
    Some(u)
}

/// When nothing meets every constraint: the command, among standing still
/// and fixed directions at half and full speed, that breaks the obstacles'
/// barriers least, and among those the robots' least.
///
/// Obstacles come first: another robot takes its own share of keeping a
/// pair apart (each filter assumes the other does nothing, so the pair has
/// twice the room it needs), an obstacle takes none. Judged together, a
/// robot wedged between a moving obstacle and its neighbours stood still
/// and was run over (generated seed 7062).
fn least_violating(planes: &[HalfPlane], obstacle: &[bool], r: f64) -> DVec2 {
    // Violations within this of each other count as equal (m/s).
    const TIE_MPS: f64 = 1e-3;
    let worst = |u: DVec2| {
        let mut by = [0.0_f64; 2];
        for (h, &o) in planes.iter().zip(obstacle) {
            let k = usize::from(!o);
            by[k] = by[k].max(h.n.dot(u) - h.b);
        }
        by
    };
    let better =
        |a: [f64; 2], b: [f64; 2]| a[0] < b[0] - TIE_MPS || (a[0] <= b[0] + TIE_MPS && a[1] < b[1]);
    let mut best = DVec2::ZERO;
    let mut best_v = worst(best);
    for k in 0..FALLBACK_DIRECTIONS {
        let a = k as f64 * core::f64::consts::TAU / FALLBACK_DIRECTIONS as f64;
        for frac in [0.5, 1.0] {
            let u = DVec2::from_angle(a) * (r * frac);
            let v = worst(u);
            if better(v, best_v) {
                best = u;
                best_v = v;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn params() -> SafetyParams {
        SafetyParams {
            radius_m: 0.2,
            margin_m: 0.05,
            max_speed_mps: 0.6,
            tau_s: 2.0,
            gain_max: 1.0,
            gain_min: 1.0,
            dt_s: 0.01,
            horizon_s: 0.5,
        }
    }

    fn obstacle(x: f64, y: f64, r: f64) -> Disc {
        Disc {
            center_m: DVec2::new(x, y),
            radius_m: r,
            velocity_mps: DVec2::ZERO,
            robot: false,
            way: Way::Shared,
        }
    }

    #[test]
    fn braking_distance_is_what_the_lag_model_travels() {
        // Integrate v̇ = (g·u − v)/τ under full reverse from 0.6 m/s.
        let p = params();
        let (mut v, mut x, dt) = (0.6, 0.0, 1e-5);
        while v > 0.0 {
            x += v * dt;
            v += (-p.gain_min * p.max_speed_mps - v) / p.tau_s * dt;
        }
        let b = braking_m(&p, 0.6, p.gain_min * p.max_speed_mps);
        assert!((x - b).abs() < 1e-4, "simulated {x}, formula {b}");
    }

    #[test]
    fn far_from_everything_the_command_is_untouched_bit_for_bit() {
        let mut f = SafetyFilter::new(params());
        let u = DVec2::new(0.3, -0.123456789);
        let out = f.filter(u, DVec2::new(0.3, 0.0), &[obstacle(5.0, 0.0, 0.3)]);
        assert_eq!(out.velocity_mps, u);
        assert_eq!(out.correction_mps, 0.0);
    }

    /// Fly the lag model straight at an obstacle for `secs`: the smallest gap.
    fn fly_at(disc: Disc, v0: DVec2, nominal: DVec2, secs: f64) -> f64 {
        let p = params();
        let mut f = SafetyFilter::new(p);
        let (mut pos, mut v) = (DVec2::ZERO, v0);
        let beta = 1.0 - (-p.dt_s / p.tau_s).exp();
        let mut gap = f64::MAX;
        let mut c = disc.center_m;
        for _ in 0..(secs / p.dt_s) as usize {
            let rel = Disc {
                center_m: c - pos,
                ..disc
            };
            let u = f.filter(nominal, v, &[rel]).velocity_mps;
            let v_next = v + (u * p.gain_max - v) * beta;
            pos += (v + v_next) * 0.5 * p.dt_s;
            v = v_next;
            c += disc.velocity_mps * p.dt_s;
            gap = gap.min((c - pos).length() - disc.radius_m - p.radius_m);
        }
        gap
    }

    #[test]
    fn a_robot_at_full_speed_stops_short_of_an_obstacle_despite_its_lag() {
        let gap = fly_at(
            obstacle(2.0, 0.0, 0.3),
            DVec2::new(0.6, 0.0),
            DVec2::new(0.6, 0.0),
            30.0,
        );
        assert!(gap > 0.0, "touched: gap {gap}");
        assert!(gap < 0.2, "stopped too far off: {gap}");
    }

    #[test]
    fn an_obstacle_walking_at_the_robot_is_fled() {
        let d = Disc {
            velocity_mps: DVec2::new(-0.2, 0.0),
            ..obstacle(2.5, 0.0, 0.3)
        };
        let gap = fly_at(d, DVec2::ZERO, DVec2::ZERO, 20.0);
        assert!(gap > 0.0, "run over: gap {gap}");
    }

    #[test]
    fn a_command_at_an_obstacle_slides_past_it_off_centre() {
        let p = params();
        let mut f = SafetyFilter::new(p);
        // Right at the barrier, heading at the obstacle a little off centre.
        let out = f.filter(
            DVec2::new(0.6, 0.05),
            DVec2::new(0.3, 0.0),
            &[obstacle(0.8, 0.0, 0.3)],
        );
        assert!(out.correction_mps > 0.0);
        assert!(out.velocity_mps.x < 0.6);
        assert!(out.velocity_mps.y > 0.0, "slides to the free side: {out:?}");
    }

    /// Fly the lag model from the origin toward `goal` past static
    /// obstacles for `secs`: the time the goal was reached (within 0.1 m)
    /// and the smallest gap to any obstacle.
    fn fly_to(
        mut f: SafetyFilter,
        goal: DVec2,
        obstacles: &[Disc],
        secs: f64,
    ) -> (Option<f64>, f64) {
        let p = params();
        let beta = 1.0 - (-p.dt_s / p.tau_s).exp();
        let (mut pos, mut v) = (DVec2::ZERO, DVec2::ZERO);
        let mut gap = f64::MAX;
        let mut rel = [obstacle(0.0, 0.0, 0.0); 4];
        for k in 0..(secs / p.dt_s) as usize {
            if (goal - pos).length() < 0.1 {
                return (Some(k as f64 * p.dt_s), gap);
            }
            for (r, o) in rel.iter_mut().zip(obstacles) {
                *r = Disc {
                    center_m: o.center_m - pos,
                    ..*o
                };
            }
            let nominal = ((goal - pos) * 0.5).clamp_length_max(p.max_speed_mps);
            let u = f.filter(nominal, v, &rel[..obstacles.len()]).velocity_mps;
            let v_next = v + (u * p.gain_max - v) * beta;
            pos += (v + v_next) * 0.5 * p.dt_s;
            v = v_next;
            for o in obstacles {
                gap = gap.min((o.center_m - pos).length() - o.radius_m - p.radius_m);
            }
        }
        (None, gap)
    }

    #[test]
    fn a_sliding_robot_goes_round_an_obstacle_dead_ahead_where_a_plain_one_stalls() {
        // The goal straight behind a circle: least squares keeps only the
        // nominal's tiny component along the barrier.
        let obstacles = [obstacle(2.0, 0.0, 0.4)];
        let goal = DVec2::new(4.0, 0.0);
        let (plain, _) = fly_to(SafetyFilter::new(params()), goal, &obstacles, 60.0);
        let (slid, gap) = fly_to(
            SafetyFilter::new(params()).sliding(),
            goal,
            &obstacles,
            60.0,
        );
        assert_eq!(
            plain, None,
            "the plain filter reached the goal: the test shows nothing"
        );
        let t = slid.expect("the sliding filter reached the goal");
        assert!(t < 40.0, "slid round in {t} s");
        assert!(gap > 0.0, "touched while sliding: gap {gap}");
    }

    #[test]
    fn a_sliding_robot_comes_out_of_a_nook_between_two_obstacles() {
        // Two circles too close to pass between, the goal behind the gap:
        // the robot drives into the nook. Sliding along the most-blocking
        // tangent swung from wall to wall there and stood still (generated
        // seed 10097); turning one way past every blocked direction follows
        // one wall out and round.
        let obstacles = [obstacle(1.5, 0.36, 0.3), obstacle(1.5, -0.36, 0.3)];
        let goal = DVec2::new(3.5, 0.05);
        let (plain, _) = fly_to(SafetyFilter::new(params()), goal, &obstacles, 90.0);
        let (slid, gap) = fly_to(
            SafetyFilter::new(params()).sliding(),
            goal,
            &obstacles,
            90.0,
        );
        assert_eq!(
            plain, None,
            "the plain filter got out: the test shows nothing"
        );
        let t = slid.expect("the sliding filter came out of the nook");
        assert!(gap > 0.0, "touched on the way out: gap {gap}");
        assert!(t < 60.0, "out and round in {t} s");
    }

    #[test]
    fn the_free_turn_is_the_least_turn_past_every_blocked_arc() {
        let speed = 0.5;
        // Dead ahead, b = 0: the directions within 90° of it are blocked.
        let ahead = HalfPlane {
            n: DVec2::X,
            b: 0.0,
        };
        let left = free_turn(&[ahead], DVec2::X, speed, 1.0, 0.0).unwrap();
        assert!((left - FRAC_PI_2).abs() < 1e-6, "{left}");
        // A second wall 45° to the left, tighter (cos β = −0.5: β = 120°),
        // pushes the left turn on to 165°; the right turn stays at 90°.
        let wall = HalfPlane {
            n: DVec2::from_angle(FRAC_PI_4),
            b: -0.5 * speed,
        };
        let l = free_turn(&[ahead, wall], DVec2::X, speed, 1.0, 0.0).unwrap();
        assert!((l - (FRAC_PI_4 + 2.0 * PI / 3.0)).abs() < 1e-6, "{l}");
        let r = free_turn(&[ahead, wall], DVec2::X, speed, -1.0, 0.0).unwrap();
        assert!((r - FRAC_PI_2).abs() < 1e-6, "{r}");
        // What it finds meets every constraint.
        for (turn, side) in [(l, 1.0), (r, -1.0)] {
            let u = DVec2::from_angle(side * turn) * speed;
            assert!(u.dot(ahead.n) <= ahead.b + 1e-9 && u.dot(wall.n) <= wall.b + 1e-9);
        }
        // Searched from a later turn: a free one is kept as it is; a
        // blocked one moves on, round past a full turn if need be.
        let kept = free_turn(&[ahead], DVec2::X, speed, 1.0, 2.0).unwrap();
        assert!((kept - 2.0).abs() < 1e-9, "{kept}");
        let round = free_turn(&[ahead], DVec2::X, speed, 1.0, 5.0).unwrap();
        assert!((round - FRAC_PI_2).abs() < 1e-6, "{round}");
        // A wall that blocks every direction at this speed: none.
        let shut = HalfPlane {
            n: DVec2::Y,
            b: -speed,
        };
        assert_eq!(free_turn(&[ahead, shut], DVec2::X, speed, 1.0, 0.0), None);
    }

    #[test]
    fn a_slide_keeps_its_side_while_the_nominal_wobbles_across_the_centre_line() {
        // Pressed against the barrier: the plain filter would crawl.
        let mut f = SafetyFilter::new(params()).sliding();
        let o = [obstacle(0.55, 0.0, 0.3)];
        let v = DVec2::ZERO;
        let sides: Vec<f64> = (0..20)
            .map(|k| {
                // Leans left, then right, then left, by a hair.
                let lean = if k % 2 == 0 { 0.01 } else { -0.01 };
                f.filter(DVec2::new(0.6, lean), v, &o)
                    .velocity_mps
                    .y
                    .signum()
            })
            .collect();
        assert!(
            sides.iter().all(|&s| s == sides[0]),
            "side flipped: {sides:?}"
        );
        // Forced to the other side, it goes there.
        f.slide_side(-sides[0]);
        let u = f.filter(DVec2::new(0.6, 0.01), v, &o).velocity_mps;
        assert_eq!(u.y.signum(), -sides[0], "{u:?}");
    }

    #[test]
    fn boxed_in_the_obstacle_is_kept_before_the_robots() {
        // Inside an obstacle's margin, with a robot where fleeing goes: the
        // least-bad command still backs away from the obstacle.
        let mut f = SafetyFilter::new(params());
        let wall = obstacle(0.5, 0.0, 0.28);
        let robot = Disc {
            robot: true,
            way: Way::Shared,
            ..obstacle(-0.42, 0.0, 0.2)
        };
        let out = f.filter(DVec2::new(0.3, 0.0), DVec2::ZERO, &[wall, robot]);
        assert!(!out.feasible, "not boxed in: {out:?}");
        assert!(
            out.velocity_mps.x < 0.0,
            "did not back away from the obstacle: {out:?}"
        );
    }

    #[test]
    fn an_obstacle_walking_away_is_not_banked_on_but_a_robot_is() {
        // Closing at 0.3 m/s on something walking away at 0.3 m/s, 0.1 m off.
        let v = DVec2::new(0.3, 0.0);
        let away = |robot| Disc {
            velocity_mps: DVec2::new(0.3, 0.0),
            robot,
            ..obstacle(0.6, 0.0, 0.25)
        };
        let mut f = SafetyFilter::new(params());
        let obstacle_out = f.filter(v, v, &[away(false)]);
        let robot_out = f.filter(v, v, &[away(true)]);
        assert!(obstacle_out.velocity_mps.x < 0.3, "{obstacle_out:?}");
        assert_eq!(robot_out.velocity_mps, v);
    }

    #[test]
    fn with_the_right_of_way_a_robot_closing_is_not_fled_but_none_is_driven_into() {
        let robot = |x: f64, y: f64, w: DVec2, way: Way| Disc {
            center_m: DVec2::new(x, y),
            radius_m: 0.2,
            velocity_mps: w,
            robot: true,
            way,
        };
        // A robot cutting across from the left at 0.5 m/s.
        let cutting = |way| [robot(0.0, 0.7, DVec2::new(0.0, -0.5), way)];
        let (nominal, v) = (DVec2::new(0.3, 0.0), DVec2::new(0.3, 0.0));
        let shared = SafetyFilter::new(params()).filter(nominal, v, &cutting(Way::Shared));
        assert!(
            shared.correction_mps > 0.01,
            "shared, it is fled: {shared:?}"
        );
        let ours = SafetyFilter::new(params()).filter(nominal, v, &cutting(Way::Ours));
        assert_eq!(ours.velocity_mps, nominal, "ours: the way is kept");
        // A robot standing in the way is not driven into.
        let ahead = [robot(0.75, 0.0, DVec2::ZERO, Way::Ours)];
        let (nominal, v) = (DVec2::new(0.6, 0.0), DVec2::new(0.6, 0.0));
        let out = SafetyFilter::new(params()).filter(nominal, v, &ahead);
        assert!(out.velocity_mps.x < 0.3, "it brakes for it: {out:?}");
        // One pulling away is banked on, shared or ours, but not when it has
        // the right of way: it may stop at any moment.
        let pulling = |way| [robot(0.75, 0.0, DVec2::new(0.6, 0.0), way)];
        for way in [Way::Shared, Way::Ours] {
            let out = SafetyFilter::new(params()).filter(nominal, v, &pulling(way));
            assert_eq!(out.velocity_mps, nominal, "{way:?}: banked on");
        }
        let theirs = SafetyFilter::new(params()).filter(nominal, v, &pulling(Way::Theirs));
        assert!(
            theirs.velocity_mps.x < 0.3,
            "theirs: not banked on: {theirs:?}"
        );
    }

    #[test]
    fn two_robots_head_on_pass_each_other() {
        let p = params();
        let beta = 1.0 - (-p.dt_s / p.tau_s).exp();
        let mut fa = SafetyFilter::new(p);
        let mut fb = SafetyFilter::new(p);
        let (mut a, mut b) = (DVec2::new(-2.0, 0.0), DVec2::new(2.0, 0.0));
        let (mut va, mut vb) = (DVec2::ZERO, DVec2::ZERO);
        let mut gap = f64::MAX;
        for _ in 0..6000 {
            let goal_a = DVec2::new(3.0, 0.0) - a;
            let goal_b = DVec2::new(-3.0, 0.0) - b;
            let ua = fa
                .filter(
                    (goal_a * 0.5).clamp_length_max(0.6),
                    va,
                    &[Disc {
                        center_m: b - a,
                        radius_m: 0.2,
                        velocity_mps: vb,
                        robot: true,
                        way: Way::Shared,
                    }],
                )
                .velocity_mps;
            let ub = fb
                .filter(
                    (goal_b * 0.5).clamp_length_max(0.6),
                    vb,
                    &[Disc {
                        center_m: a - b,
                        radius_m: 0.2,
                        velocity_mps: va,
                        robot: true,
                        way: Way::Shared,
                    }],
                )
                .velocity_mps;
            va += (ua - va) * beta;
            vb += (ub - vb) * beta;
            a += va * p.dt_s;
            b += vb * p.dt_s;
            gap = gap.min((a - b).length() - 0.4);
        }
        assert!(gap > 0.0, "collided: {gap}");
        assert!(a.x > 2.5 && b.x < -2.5, "deadlocked: a {a} b {b}");
    }

    #[test]
    fn boxed_in_the_least_bad_command_is_taken() {
        let p = params();
        let mut f = SafetyFilter::new(p);
        // Already inside both barriers, at rest: no command opens both gaps.
        let out = f.filter(
            DVec2::new(0.6, 0.0),
            DVec2::ZERO,
            &[obstacle(0.25, 0.0, 0.1), obstacle(-0.25, 0.0, 0.1)],
        );
        assert!(!out.feasible);
        assert!(out.velocity_mps.length() <= p.max_speed_mps + 1e-12);
        assert!(
            out.velocity_mps.x.abs() < 1e-9,
            "neither side is given away: {out:?}"
        );
    }

    #[test]
    fn the_solve_is_the_nearest_feasible_point() {
        // Two half-planes x ≤ 0.1, y ≤ 0.2 and the disc: from (1, 1) the
        // nearest point is their corner.
        let planes = [
            HalfPlane {
                n: DVec2::X,
                b: 0.1,
            },
            HalfPlane {
                n: DVec2::Y,
                b: 0.2,
            },
        ];
        let u = solve(&planes, DVec2::new(1.0, 1.0), 0.6).expect("feasible");
        assert!((u - DVec2::new(0.1, 0.2)).length() < 1e-12, "{u}");
        // Infeasible: x ≤ −1 with a 0.6 disc.
        assert!(
            solve(
                &[HalfPlane {
                    n: DVec2::X,
                    b: -1.0
                }],
                DVec2::ZERO,
                0.6
            )
            .is_none()
        );
    }
}
