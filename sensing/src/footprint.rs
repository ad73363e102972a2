//! Obstacle footprints in the world frame (metres, radians).
//!
//! A [`Footprint`] is what a scenario says an obstacle is: a rotated box, a
//! simple polygon (convex or not, either winding) or a circle. Everything the
//! detector does with it goes through a [`PreparedFootprint`], built once by
//! [`Footprint::prepare`]: the outline as a counter-clockwise `f64` polygon,
//! its convex decomposition (the clipper in [`crate::region`] only clips
//! convex pieces), area, centroid, bounding box, and a parry2d shape for
//! clearance queries. Preparation is where a footprint is validated, so a
//! detection tick on prepared footprints cannot fail.
//!
//! Circles become polygons *circumscribing* the true circle (every edge is
//! tangent to it), so the polygon contains the obstacle and the visible
//! region errs on the safe side by at most [`ARC_TOLERANCE_M`].

use glam::{DVec2, Vec2};
use parry2d::math::Pose as ParryPose;
use parry2d::query::PointQuery;
use parry2d::shape::{Ball, Cuboid, Polyline, SharedShape};
use std::collections::HashMap;
use std::f64::consts::PI;

/// Largest distance between a true arc (a circular obstacle, the edge of the
/// field of view) and the polygon that stands in for it: 0.1 mm.
pub const ARC_TOLERANCE_M: f64 = 1.0e-4;

/// Polygons smaller than this (a 1 µm square) are rejected as degenerate.
pub const MIN_POLYGON_AREA_M2: f64 = 1.0e-12;

/// Upper bound on the segments of one polygonised circle or arc; reached only
/// for radii above ~80 km, where the chord error then exceeds the tolerance.
pub const MAX_ARC_SEGMENTS: usize = 1 << 16;

/// The footprint of one obstacle, world frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Footprint {
    /// A rectangle of `size` (width along its own x, height along its own y)
    /// centred on `center`, rotated counter-clockwise by `rotation_rad`.
    Box {
        center: DVec2,
        size: DVec2,
        rotation_rad: f64,
    },
    /// A simple polygon (no self-intersection, no touching edges), convex or
    /// not, either winding. A repeated closing vertex and collinear vertices
    /// are accepted and removed.
    Polygon(Vec<DVec2>),
    /// A disc.
    Circle { center: DVec2, radius_m: f64 },
}

/// Why a footprint cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FootprintError {
    #[error("center must be two finite numbers, got [{x}, {y}]")]
    NonFiniteCenter { x: f64, y: f64 },
    #[error("size must be two positive finite numbers, got [{width}, {height}]")]
    BadBoxSize { width: f64, height: f64 },
    #[error("rotation_rad must be finite, got {rotation_rad}")]
    NonFiniteRotation { rotation_rad: f64 },
    #[error("radius_m must be a positive finite number, got {radius_m}")]
    BadRadius { radius_m: f64 },
    #[error("vertex {index} must be two finite numbers, got [{x}, {y}]")]
    NonFiniteVertex { index: usize, x: f64, y: f64 },
    #[error(
        "a polygon needs at least 3 distinct, non-collinear vertices, got {count} \
         (after removing repeated and collinear ones)"
    )]
    TooFewVertices { count: usize },
    #[error("polygon area {area_m2:e} m² is below {MIN_POLYGON_AREA_M2:e} m²; it is degenerate")]
    ZeroArea { area_m2: f64 },
    #[error(
        "edge {}->{} meets edge {}->{}; a footprint must be a simple polygon \
         (no crossing, touching or doubling back)",
        .first[0], .first[1], .second[0], .second[1]
    )]
    SelfIntersecting {
        first: [usize; 2],
        second: [usize; 2],
    },
}

impl FootprintError {
    /// The name of the offending field of the footprint, for error paths such
    /// as `obstacles[2].box.size`; `None` for polygon errors about the whole
    /// polygon.
    pub fn field(&self) -> Option<&'static str> {
        match self {
            Self::NonFiniteCenter { .. } => Some("center"),
            Self::BadBoxSize { .. } => Some("size"),
            Self::NonFiniteRotation { .. } => Some("rotation_rad"),
            Self::BadRadius { .. } => Some("radius_m"),
            _ => None,
        }
    }

    /// The input index of the offending vertex, if the error is about one.
    pub fn vertex(&self) -> Option<usize> {
        match self {
            Self::NonFiniteVertex { index, .. } => Some(*index),
            _ => None,
        }
    }
}

impl Footprint {
    /// A validated polygon footprint.
    pub fn polygon(vertices: Vec<DVec2>) -> Result<Self, FootprintError> {
        let footprint = Self::Polygon(vertices);
        footprint.validate()?;
        Ok(footprint)
    }

    /// An axis-aligned box with the given centre and size.
    pub fn axis_box(center: DVec2, size: DVec2) -> Self {
        Self::Box {
            center,
            size,
            rotation_rad: 0.0,
        }
    }

    /// Checks the footprint; `Ok` means [`Footprint::prepare`] succeeds.
    pub fn validate(&self) -> Result<(), FootprintError> {
        match self {
            Self::Box {
                center,
                size,
                rotation_rad,
            } => {
                check_center(*center)?;
                if !(size.x.is_finite() && size.y.is_finite() && size.x > 0.0 && size.y > 0.0) {
                    return Err(FootprintError::BadBoxSize {
                        width: size.x,
                        height: size.y,
                    });
                }
                if !rotation_rad.is_finite() {
                    return Err(FootprintError::NonFiniteRotation {
                        rotation_rad: *rotation_rad,
                    });
                }
                Ok(())
            }
            Self::Circle { center, radius_m } => {
                check_center(*center)?;
                if !(radius_m.is_finite() && *radius_m > 0.0) {
                    return Err(FootprintError::BadRadius {
                        radius_m: *radius_m,
                    });
                }
                Ok(())
            }
            Self::Polygon(vertices) => clean_polygon(vertices).map(|_| ()),
        }
    }

    /// The footprint as a counter-clockwise polygon: the four corners of a
    /// box, the cleaned outline of a polygon, or for a circle the regular
    /// polygon circumscribing it (see [`circle_polygon`]).
    pub fn to_polygon(&self) -> Result<Vec<DVec2>, FootprintError> {
        self.validate()?;
        Ok(match self {
            Self::Box {
                center,
                size,
                rotation_rad,
            } => box_corners(*center, *size, *rotation_rad).to_vec(),
            Self::Circle { center, radius_m } => circle_polygon(*center, *radius_m),
            Self::Polygon(vertices) => clean_polygon(vertices)?.0,
        })
    }

    /// Signed area in m²: positive for a counter-clockwise polygon, negative
    /// for a clockwise one; boxes and circles are positive and exact (πr² for
    /// a circle, not the area of its polygon).
    pub fn signed_area(&self) -> f64 {
        match self {
            Self::Box { size, .. } => size.x * size.y,
            Self::Circle { radius_m, .. } => PI * radius_m * radius_m,
            Self::Polygon(vertices) => signed_area(vertices),
        }
    }

    /// Area centroid; `None` for a polygon of (near) zero area.
    pub fn centroid(&self) -> Option<DVec2> {
        match self {
            Self::Box { center, .. } | Self::Circle { center, .. } => Some(*center),
            Self::Polygon(vertices) => area_centroid(vertices),
        }
    }

    /// The same footprint moved by `offset`.
    pub fn translated(&self, offset: DVec2) -> Self {
        match self {
            Self::Box {
                center,
                size,
                rotation_rad,
            } => Self::Box {
                center: *center + offset,
                size: *size,
                rotation_rad: *rotation_rad,
            },
            Self::Circle { center, radius_m } => Self::Circle {
                center: *center + offset,
                radius_m: *radius_m,
            },
            Self::Polygon(vertices) => {
                Self::Polygon(vertices.iter().map(|v| *v + offset).collect())
            }
        }
    }

    /// Validates the footprint and builds everything a detection tick needs.
    pub fn prepare(&self) -> Result<PreparedFootprint, FootprintError> {
        self.validate()?;
        Ok(match self {
            Self::Box {
                center,
                size,
                rotation_rad,
            } => {
                let ring = box_corners(*center, *size, *rotation_rad).to_vec();
                let collider = Collider::Cuboid {
                    shape: Cuboid::new((*size * 0.5).as_vec2()),
                    pose: ParryPose::rotation(*rotation_rad as f32),
                };
                PreparedFootprint::from_convex(ring, *center, collider)
            }
            Self::Circle { center, radius_m } => {
                let ring = circle_polygon(*center, *radius_m);
                let collider = Collider::Ball(Ball::new(*radius_m as f32));
                PreparedFootprint::from_convex(ring, *center, collider)
            }
            Self::Polygon(vertices) => {
                let (ring, _) = clean_polygon(vertices)?;
                PreparedFootprint::from_simple_polygon(ring)
            }
        })
    }

    /// Signed clearance in metres between a robot circle and the true
    /// footprint: positive = gap, negative = penetration depth. Prepares the
    /// footprint each call; prefer [`PreparedFootprint::distance_to_circle`]
    /// in a loop.
    pub fn distance_to_circle(&self, center: DVec2, radius_m: f64) -> Result<f64, FootprintError> {
        Ok(self.prepare()?.distance_to_circle(center, radius_m))
    }
}

fn check_center(center: DVec2) -> Result<(), FootprintError> {
    if center.is_finite() {
        Ok(())
    } else {
        Err(FootprintError::NonFiniteCenter {
            x: center.x,
            y: center.y,
        })
    }
}

/// Corners of a box, counter-clockwise.
fn box_corners(center: DVec2, size: DVec2, rotation_rad: f64) -> [DVec2; 4] {
    let rot = DVec2::from_angle(rotation_rad);
    let h = size * 0.5;
    [
        DVec2::new(-h.x, -h.y),
        DVec2::new(h.x, -h.y),
        DVec2::new(h.x, h.y),
        DVec2::new(-h.x, h.y),
    ]
    .map(|c| center + rot.rotate(c))
}

/// Number of edges of the regular polygon circumscribing a circle of radius
/// `radius_m` whose vertices stay within [`ARC_TOLERANCE_M`] of the circle:
/// the vertices sit at `r / cos(π/n)`, so `n = ⌈π / acos(r / (r + tol))⌉`,
/// at least 8 and at most [`MAX_ARC_SEGMENTS`].
pub fn circle_segments(radius_m: f64) -> usize {
    let half_step = (radius_m / (radius_m + ARC_TOLERANCE_M)).acos();
    let n = (PI / half_step).ceil();
    if n.is_finite() {
        (n as usize).clamp(8, MAX_ARC_SEGMENTS)
    } else {
        MAX_ARC_SEGMENTS
    }
}

/// The regular polygon circumscribing the circle (`center`, `radius_m`),
/// counter-clockwise: [`circle_segments`] edges, each tangent to the circle
/// at angle `2πk/n`, vertices at radius `r / cos(π/n)` between the tangent
/// points. It contains the disc, and no point of it is farther than
/// [`ARC_TOLERANCE_M`] from the circle (the Hausdorff distance is
/// `r (1/cos(π/n) − 1)`).
pub fn circle_polygon(center: DVec2, radius_m: f64) -> Vec<DVec2> {
    let n = circle_segments(radius_m);
    let half_step = PI / n as f64;
    let vertex_radius = radius_m / half_step.cos();
    (0..n)
        .map(|k| center + DVec2::from_angle((2 * k + 1) as f64 * half_step) * vertex_radius)
        .collect()
}

// ---------------------------------------------------------------------------
// Polygon primitives shared with the region module.

/// `(b − a) × (c − a)`: positive when a→b→c turns left.
#[inline]
pub(crate) fn orient(a: DVec2, b: DVec2, c: DVec2) -> f64 {
    (b - a).perp_dot(c - a)
}

/// Signed area of a polygon (shoelace, relative to its first vertex for
/// precision far from the origin): positive when counter-clockwise.
pub fn signed_area(polygon: &[DVec2]) -> f64 {
    area_and_moment(polygon, polygon.first().copied().unwrap_or(DVec2::ZERO)).0
}

/// Area centroid of a polygon; `None` when its area is (near) zero.
pub fn area_centroid(polygon: &[DVec2]) -> Option<DVec2> {
    let origin = polygon.first().copied()?;
    let (area, moment) = area_and_moment(polygon, origin);
    if area.abs() < f64::MIN_POSITIVE * 1.0e6 || !area.is_finite() {
        return None;
    }
    Some(origin + moment / area)
}

/// Signed area and first moment of area about `origin`, so that the centroid
/// is `origin + moment / area`. Summing these over the pieces of a region
/// gives the centroid of their union.
pub(crate) fn area_and_moment(polygon: &[DVec2], origin: DVec2) -> (f64, DVec2) {
    let n = polygon.len();
    if n < 3 {
        return (0.0, DVec2::ZERO);
    }
    let mut twice_area = 0.0;
    let mut moment6 = DVec2::ZERO;
    let mut prev = polygon[n - 1] - origin;
    for &v in polygon {
        let cur = v - origin;
        let c = prev.perp_dot(cur);
        twice_area += c;
        moment6 += (prev + cur) * c;
        prev = cur;
    }
    (twice_area * 0.5, moment6 / 6.0)
}

/// Axis-aligned bounds `[min, max]` of a point set.
pub(crate) fn bounds(points: &[DVec2]) -> [DVec2; 2] {
    points.iter().fold(
        [DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY)],
        |[lo, hi], p| [lo.min(*p), hi.max(*p)],
    )
}

/// Whether two closed boxes overlap.
#[inline]
pub(crate) fn bounds_overlap(a: &[DVec2; 2], b: &[DVec2; 2]) -> bool {
    a[0].x <= b[1].x && b[0].x <= a[1].x && a[0].y <= b[1].y && b[0].y <= a[1].y
}

/// Point in a simple polygon (crossing number, half-open rule). Points on the
/// boundary may go either way.
pub(crate) fn point_in_polygon(polygon: &[DVec2], p: DVec2) -> bool {
    let mut inside = false;
    let mut prev = match polygon.last() {
        Some(v) => *v,
        None => return false,
    };
    for &cur in polygon {
        if (cur.y > p.y) != (prev.y > p.y) {
            let x = prev.x + (p.y - prev.y) / (cur.y - prev.y) * (cur.x - prev.x);
            if p.x < x {
                inside = !inside;
            }
        }
        prev = cur;
    }
    inside
}

/// Closed segments `[p1, p2]` and `[p3, p4]` share at least one point.
fn segments_meet(p1: DVec2, p2: DVec2, p3: DVec2, p4: DVec2) -> bool {
    // A point within rounding of a line is on it: two collinear edges of a
    // rotated U (disjoint, on one line) otherwise "cross" on the signs of
    // ±1e-17 and a valid polygon is refused.
    let scale = [p1, p2, p3, p4]
        .iter()
        .map(|p| p.abs().max_element())
        .fold(1.0, f64::max);
    let snap = |d: f64, len: f64| {
        if d.abs() <= 1e-12 * scale * len {
            0.0
        } else {
            d
        }
    };
    let (l12, l34) = ((p2 - p1).length(), (p4 - p3).length());
    let d1 = snap(orient(p3, p4, p1), l34);
    let d2 = snap(orient(p3, p4, p2), l34);
    let d3 = snap(orient(p1, p2, p3), l12);
    let d4 = snap(orient(p1, p2, p4), l12);
    let straddles = |a: f64, b: f64| (a > 0.0 && b < 0.0) || (a < 0.0 && b > 0.0);
    if straddles(d1, d2) && straddles(d3, d4) {
        return true;
    }
    let on = |a: DVec2, b: DVec2, p: DVec2| {
        p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
    };
    (d1 == 0.0 && on(p3, p4, p1))
        || (d2 == 0.0 && on(p3, p4, p2))
        || (d3 == 0.0 && on(p1, p2, p3))
        || (d4 == 0.0 && on(p1, p2, p4))
}

/// Validates a polygon and returns it counter-clockwise with repeated and
/// collinear vertices removed, with the input index of every kept vertex.
fn clean_polygon(vertices: &[DVec2]) -> Result<(Vec<DVec2>, Vec<usize>), FootprintError> {
    if let Some((index, v)) = vertices.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FootprintError::NonFiniteVertex {
            index,
            x: v.x,
            y: v.y,
        });
    }
    // Repeated consecutive vertices (including a closing copy of the first).
    let mut ring: Vec<(DVec2, usize)> = Vec::with_capacity(vertices.len());
    for (i, &v) in vertices.iter().enumerate() {
        if ring.last().is_none_or(|(last, _)| *last != v) {
            ring.push((v, i));
        }
    }
    while ring.len() > 1 && ring.first().map(|f| f.0) == ring.last().map(|l| l.0) {
        ring.pop();
    }
    // Collinear vertices that continue straight on are dropped; a vertex where
    // the outline doubles back on itself is an overlap of two edges.
    let mut changed = true;
    while changed && ring.len() >= 3 {
        changed = false;
        let n = ring.len();
        for i in 0..n {
            let (a, ia) = ring[(i + n - 1) % n];
            let (b, ib) = ring[i];
            let (c, ic) = ring[(i + 1) % n];
            if orient(a, b, c) == 0.0 {
                if (b - a).dot(c - b) < 0.0 {
                    return Err(FootprintError::SelfIntersecting {
                        first: [ia, ib],
                        second: [ib, ic],
                    });
                }
                ring.remove(i);
                changed = true;
                break;
            }
        }
    }
    if ring.len() < 3 {
        return Err(FootprintError::TooFewVertices { count: ring.len() });
    }
    let n = ring.len();
    for i in 0..n {
        for j in (i + 1)..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if adjacent {
                continue;
            }
            let (a, ia) = ring[i];
            let (b, ib) = ring[(i + 1) % n];
            let (c, ic) = ring[j];
            let (d, id) = ring[(j + 1) % n];
            if segments_meet(a, b, c, d) {
                return Err(FootprintError::SelfIntersecting {
                    first: [ia, ib],
                    second: [ic, id],
                });
            }
        }
    }
    let (mut points, mut indices): (Vec<DVec2>, Vec<usize>) = ring.into_iter().unzip();
    let area = signed_area(&points);
    if area.abs() < MIN_POLYGON_AREA_M2 {
        return Err(FootprintError::ZeroArea {
            area_m2: area.abs(),
        });
    }
    if area < 0.0 {
        points.reverse();
        indices.reverse();
    }
    Ok((points, indices))
}

fn is_strictly_convex(ring: &[DVec2]) -> bool {
    let n = ring.len();
    (0..n).all(|i| orient(ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]) > 0.0)
}

/// Ear-clipping triangulation of a simple counter-clockwise polygon without
/// collinear vertices. O(n³) worst case, fine for obstacle outlines.
fn triangulate(ring: &[DVec2]) -> Vec<[usize; 3]> {
    let n = ring.len();
    let mut prev: Vec<usize> = (0..n).map(|i| (i + n - 1) % n).collect();
    let mut next: Vec<usize> = (0..n).map(|i| (i + 1) % n).collect();
    let mut triangles = Vec::with_capacity(n.saturating_sub(2));
    let mut remaining = n;
    let mut i = 0;
    let mut misses = 0;
    let is_ear = |prev: &[usize], next: &[usize], b: usize| {
        let (a, c) = (prev[b], next[b]);
        let (pa, pb, pc) = (ring[a], ring[b], ring[c]);
        if orient(pa, pb, pc) <= 0.0 {
            return false;
        }
        let mut j = next[c];
        while j != a {
            let p = ring[j];
            let touches =
                orient(pa, pb, p) >= 0.0 && orient(pb, pc, p) >= 0.0 && orient(pc, pa, p) >= 0.0;
            if touches && p != pa && p != pb && p != pc {
                return false;
            }
            j = next[j];
        }
        true
    };
    while remaining > 3 {
        let ear = if is_ear(&prev, &next, i) {
            Some(i)
        } else {
            misses += 1;
            if misses > remaining {
                // Rounding left no clean ear (near-degenerate input): cut the
                // most convex corner so the loop always ends.
                let mut best = i;
                let mut best_turn = f64::NEG_INFINITY;
                let mut j = i;
                for _ in 0..remaining {
                    let turn = orient(ring[prev[j]], ring[j], ring[next[j]]);
                    if turn > best_turn {
                        best_turn = turn;
                        best = j;
                    }
                    j = next[j];
                }
                Some(best)
            } else {
                None
            }
        };
        match ear {
            Some(b) => {
                let (a, c) = (prev[b], next[b]);
                if orient(ring[a], ring[b], ring[c]) > 0.0 {
                    triangles.push([a, b, c]);
                }
                next[a] = c;
                prev[c] = a;
                remaining -= 1;
                i = c;
                misses = 0;
            }
            None => i = next[i],
        }
    }
    let (a, c) = (prev[i], next[i]);
    if orient(ring[a], ring[i], ring[c]) > 0.0 {
        triangles.push([a, i, c]);
    }
    triangles
}

/// Hertel–Mehlhorn: merge triangles across diagonals while the union stays
/// convex. At most four times the minimum number of convex parts.
fn convex_parts(ring: &[DVec2]) -> Vec<Vec<usize>> {
    let triangles = triangulate(ring);
    let mut parts: Vec<Vec<usize>> = triangles.iter().map(|t| t.to_vec()).collect();
    let mut alive = vec![true; parts.len()];
    let mut owner: HashMap<(usize, usize), usize> = HashMap::new();
    for (id, t) in triangles.iter().enumerate() {
        for k in 0..3 {
            owner.insert((t[k], t[(k + 1) % 3]), id);
        }
    }
    let mut diagonals: Vec<(usize, usize)> = owner
        .keys()
        .filter(|(u, v)| u < v && owner.contains_key(&(*v, *u)))
        .copied()
        .collect();
    diagonals.sort_unstable();
    for (u, v) in diagonals {
        let (Some(&a), Some(&b)) = (owner.get(&(u, v)), owner.get(&(v, u))) else {
            continue;
        };
        if a == b {
            continue;
        }
        let ra = rotate_to_start(&parts[a], v); // v … u
        let rb = rotate_to_start(&parts[b], u); // u … v
        let (la, lb) = (ra.len(), rb.len());
        let convex_at_u = orient(ring[ra[la - 2]], ring[u], ring[rb[1]]) >= 0.0;
        let convex_at_v = orient(ring[rb[lb - 2]], ring[v], ring[ra[1]]) >= 0.0;
        if !(convex_at_u && convex_at_v) {
            continue;
        }
        let mut merged = ra;
        merged.extend_from_slice(&rb[1..lb - 1]);
        owner.remove(&(u, v));
        owner.remove(&(v, u));
        for k in 0..merged.len() {
            let e = (merged[k], merged[(k + 1) % merged.len()]);
            if let Some(o) = owner.get_mut(&e) {
                *o = a;
            }
        }
        parts[a] = merged;
        alive[b] = false;
    }
    parts
        .into_iter()
        .zip(alive)
        .filter_map(|(p, alive)| alive.then_some(p))
        .collect()
}

fn rotate_to_start(ring: &[usize], start: usize) -> Vec<usize> {
    let k = ring.iter().position(|&i| i == start).unwrap_or(0);
    ring[k..].iter().chain(&ring[..k]).copied().collect()
}

// ---------------------------------------------------------------------------

/// The parry2d shape of a footprint in its local frame (about
/// `PreparedFootprint::origin`, so `f32` keeps sub-micrometre precision
/// whatever the world coordinates).
#[derive(Debug, Clone)]
enum Collider {
    Ball(Ball),
    Cuboid {
        shape: Cuboid,
        pose: ParryPose,
    },
    /// The closed outline; inside/outside comes from an exact `f64` test on
    /// the polygon, since an open polyline has no interior.
    Outline(SharedShape),
}

/// A validated footprint with everything a detection tick needs.
#[derive(Debug, Clone)]
pub struct PreparedFootprint {
    ring: Vec<DVec2>,
    parts: Vec<Vec<DVec2>>,
    area_m2: f64,
    centroid: DVec2,
    bounds: [DVec2; 2],
    origin: DVec2,
    collider: Collider,
}

impl PreparedFootprint {
    fn from_convex(ring: Vec<DVec2>, origin: DVec2, collider: Collider) -> Self {
        let (area, moment) = area_and_moment(&ring, origin);
        Self {
            parts: vec![ring.clone()],
            bounds: bounds(&ring),
            centroid: origin + moment / area,
            area_m2: area,
            ring,
            origin,
            collider,
        }
    }

    fn from_simple_polygon(ring: Vec<DVec2>) -> Self {
        let origin = ring[0];
        let (area, moment) = area_and_moment(&ring, origin);
        let centroid = origin + moment / area;
        let parts = if is_strictly_convex(&ring) {
            vec![ring.clone()]
        } else {
            convex_parts(&ring)
                .into_iter()
                .map(|p| p.into_iter().map(|i| ring[i]).collect())
                .collect()
        };
        let local: Vec<Vec2> = ring.iter().map(|v| (*v - centroid).as_vec2()).collect();
        let n = local.len() as u32;
        let indices = (0..n).map(|i| [i, (i + 1) % n]).collect();
        let collider = Collider::Outline(SharedShape::new(Polyline::new(local, Some(indices))));
        Self {
            bounds: bounds(&ring),
            parts,
            area_m2: area,
            centroid,
            ring,
            origin: centroid,
            collider,
        }
    }

    /// The outline, counter-clockwise (a circle's circumscribed polygon).
    pub fn ring(&self) -> &[DVec2] {
        &self.ring
    }

    /// Convex counter-clockwise parts whose union is the outline; one part
    /// when the footprint is convex. Neighbouring parts share whole edges.
    pub fn parts(&self) -> &[Vec<DVec2>] {
        &self.parts
    }

    /// Area of the outline polygon, m².
    pub fn area_m2(&self) -> f64 {
        self.area_m2
    }

    /// Area centroid of the outline polygon.
    pub fn centroid(&self) -> DVec2 {
        self.centroid
    }

    /// Axis-aligned bounds `[min, max]`.
    pub fn bounds(&self) -> [DVec2; 2] {
        self.bounds
    }

    /// Moves the footprint by `offset` in place, without allocating (for a
    /// moving obstacle, once per tick).
    pub fn translate(&mut self, offset: DVec2) {
        for v in self.ring.iter_mut().chain(self.parts.iter_mut().flatten()) {
            *v += offset;
        }
        self.centroid += offset;
        self.origin += offset;
        self.bounds = [self.bounds[0] + offset, self.bounds[1] + offset];
    }

    /// A copy moved by `offset`.
    pub fn translated(&self, offset: DVec2) -> Self {
        let mut moved = self.clone();
        moved.translate(offset);
        moved
    }

    /// Signed distance from `point` to the true footprint (the circle, not
    /// its polygon): positive outside, negative inside (depth to the
    /// boundary). Computed by parry2d point queries in `f32` in the
    /// footprint's local frame: about 1e-7 relative error.
    pub fn signed_distance(&self, point: DVec2) -> f64 {
        let local = (point - self.origin).as_vec2();
        match &self.collider {
            Collider::Ball(ball) => ball.distance_to_local_point(local, false) as f64,
            Collider::Cuboid { shape, pose } => shape.distance_to_point(pose, local, false) as f64,
            Collider::Outline(outline) => {
                let d = outline.distance_to_local_point(local, true) as f64;
                if point_in_polygon(&self.ring, point) {
                    -d
                } else {
                    d
                }
            }
        }
    }

    /// Signed clearance between the circle (`center`, `radius_m`) and the
    /// true footprint: positive = gap, negative = penetration (the robot
    /// must move that far to get clear).
    ///
    /// ```
    /// use formica_sensing::footprint::Footprint;
    /// use glam::DVec2;
    /// let b = Footprint::axis_box(DVec2::ZERO, DVec2::new(0.36, 0.36)).prepare().unwrap();
    /// let gap = b.distance_to_circle(DVec2::new(1.0, 0.0), 0.15);
    /// assert!((gap - (1.0 - 0.18 - 0.15)).abs() < 1e-6);
    /// ```
    pub fn distance_to_circle(&self, center: DVec2, radius_m: f64) -> f64 {
        self.signed_distance(center) - radius_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry2d::query;

    fn v(x: f64, y: f64) -> DVec2 {
        DVec2::new(x, y)
    }

    fn l_shape() -> Vec<DVec2> {
        vec![
            v(0.0, 0.0),
            v(3.0, 0.0),
            v(3.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 3.0),
            v(0.0, 3.0),
        ]
    }

    fn u_shape() -> Vec<DVec2> {
        vec![
            v(0.0, 0.0),
            v(3.0, 0.0),
            v(3.0, 3.0),
            v(2.0, 3.0),
            v(2.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 3.0),
            v(0.0, 3.0),
        ]
    }

    #[test]
    fn box_area_centroid_and_corners() {
        let b = Footprint::Box {
            center: v(1.0, 2.0),
            size: v(0.36, 0.2),
            rotation_rad: 0.3,
        };
        let ring = b.to_polygon().unwrap();
        assert_eq!(ring.len(), 4);
        assert!((signed_area(&ring) - 0.072).abs() < 1e-15);
        assert!((b.signed_area() - 0.072).abs() < 1e-15);
        let c = area_centroid(&ring).unwrap();
        assert!((c - v(1.0, 2.0)).length() < 1e-14);
        let p = b.prepare().unwrap();
        assert!((p.area_m2() - 0.072).abs() < 1e-15);
        assert!((p.centroid() - v(1.0, 2.0)).length() < 1e-14);
    }

    #[test]
    fn clockwise_polygon_has_negative_area_and_is_reoriented() {
        let mut cw = l_shape();
        cw.reverse();
        let f = Footprint::Polygon(cw);
        assert!((f.signed_area() + 5.0).abs() < 1e-12);
        let ring = f.to_polygon().unwrap();
        assert!((signed_area(&ring) - 5.0).abs() < 1e-12);
        // Centroid of the L: (3·(1.5,0.5) + 2·(0.5,2)) / 5.
        let c = f.centroid().unwrap();
        assert!((c - v(1.1, 1.1)).length() < 1e-12, "{c}");
    }

    #[test]
    fn polygon_validation_names_the_problem() {
        let err = |vs: Vec<DVec2>| Footprint::Polygon(vs).validate().unwrap_err();
        assert_eq!(
            err(vec![v(0.0, 0.0), v(1.0, 0.0)]),
            FootprintError::TooFewVertices { count: 2 }
        );
        assert!(matches!(
            err(vec![v(0.0, 0.0), v(f64::NAN, 0.0), v(1.0, 1.0)]),
            FootprintError::NonFiniteVertex { index: 1, .. }
        ));
        // All collinear: nothing is left after removing collinear vertices.
        assert!(matches!(
            err(vec![v(0.0, 0.0), v(1.0, 0.0), v(2.0, 0.0)]),
            FootprintError::SelfIntersecting { .. } | FootprintError::TooFewVertices { .. }
        ));
        // A bow tie crosses itself.
        let bow = err(vec![v(0.0, 0.0), v(1.0, 1.0), v(1.0, 0.0), v(0.0, 1.0)]);
        assert_eq!(
            bow,
            FootprintError::SelfIntersecting {
                first: [0, 1],
                second: [2, 3]
            }
        );
        assert!(
            bow.to_string().contains("edge 0->1 meets edge 2->3"),
            "{bow}"
        );
        // Touching at a vertex is not simple either.
        assert!(matches!(
            err(vec![
                v(0.0, 0.0),
                v(2.0, 0.0),
                v(1.0, 1.0),
                v(2.0, 2.0),
                v(0.0, 2.0),
                v(1.0, 1.0)
            ]),
            FootprintError::SelfIntersecting { .. }
        ));
        assert!(matches!(
            err(vec![v(0.0, 0.0), v(1.0, 0.0), v(0.0, 1e-13)]),
            FootprintError::ZeroArea { .. }
        ));
    }

    #[test]
    fn repeated_closing_and_collinear_vertices_are_cleaned() {
        let f = Footprint::Polygon(vec![
            v(0.0, 0.0),
            v(0.5, 0.0),
            v(1.0, 0.0),
            v(1.0, 1.0),
            v(1.0, 1.0),
            v(0.0, 1.0),
            v(0.0, 0.0),
        ]);
        assert_eq!(f.to_polygon().unwrap().len(), 4);
    }

    #[test]
    fn box_and_circle_validation() {
        let bad = Footprint::Box {
            center: v(0.0, 0.0),
            size: v(0.0, 1.0),
            rotation_rad: 0.0,
        };
        let e = bad.validate().unwrap_err();
        assert_eq!(e.field(), Some("size"));
        assert!(e.to_string().contains("[0, 1]"), "{e}");
        let bad = Footprint::Circle {
            center: v(0.0, 0.0),
            radius_m: -1.0,
        };
        assert_eq!(bad.validate().unwrap_err().field(), Some("radius_m"));
    }

    #[test]
    fn circle_polygon_is_within_tolerance_and_contains_the_disc() {
        for r in [0.005, 0.05, 0.175, 1.0, 10.0] {
            let poly = circle_polygon(v(3.0, -2.0), r);
            let n = poly.len();
            assert_eq!(n, circle_segments(r));
            for p in &poly {
                let d = p.distance(v(3.0, -2.0));
                assert!(d >= r && d - r <= ARC_TOLERANCE_M, "r {r}: vertex at {d}");
            }
            // Every edge midpoint is a tangent point, at radius r.
            for i in 0..n {
                let m = (poly[i] + poly[(i + 1) % n]) * 0.5;
                assert!((m.distance(v(3.0, -2.0)) - r).abs() < 1e-12);
            }
            let area = signed_area(&poly);
            assert!(area >= PI * r * r && area - PI * r * r < 2.0 * PI * r * ARC_TOLERANCE_M);
        }
    }

    #[test]
    fn convex_decomposition_covers_the_polygon() {
        for ring in [l_shape(), u_shape()] {
            let f = Footprint::Polygon(ring.clone()).prepare().unwrap();
            assert!(f.parts().len() >= 2);
            let total: f64 = f.parts().iter().map(|p| signed_area(p)).sum();
            assert!((total - signed_area(&ring)).abs() < 1e-12);
            for part in f.parts() {
                assert!(is_weakly_convex(part), "{part:?}");
            }
        }
        let square = Footprint::Polygon(vec![v(0.0, 0.0), v(1.0, 0.0), v(1.0, 1.0), v(0.0, 1.0)]);
        assert_eq!(square.prepare().unwrap().parts().len(), 1);
    }

    fn is_weakly_convex(p: &[DVec2]) -> bool {
        let n = p.len();
        (0..n).all(|i| orient(p[(i + n - 1) % n], p[i], p[(i + 1) % n]) >= 0.0)
    }

    #[test]
    fn triangulation_of_a_comb() {
        // A comb with many reflex vertices.
        let mut ring = vec![v(0.0, 0.0), v(10.0, 0.0)];
        for k in (0..5).rev() {
            let x = 2.0 * k as f64;
            ring.extend([
                v(x + 2.0, 3.0),
                v(x + 1.5, 3.0),
                v(x + 1.5, 1.0),
                v(x + 1.0, 1.0),
            ]);
        }
        ring.pop();
        ring.push(v(0.0, 3.0));
        let f = Footprint::Polygon(ring.clone()).prepare().unwrap();
        let total: f64 = f.parts().iter().map(|p| signed_area(p)).sum();
        assert!((total - signed_area(&ring)).abs() < 1e-12, "{total}");
    }

    #[test]
    fn signed_distance_box_circle_polygon() {
        let b = Footprint::axis_box(v(5.0, 5.0), v(0.36, 0.36))
            .prepare()
            .unwrap();
        assert!((b.signed_distance(v(6.0, 5.0)) - 0.82).abs() < 1e-6);
        // Robot inside the footprint: negative, depth to the nearest side.
        assert!((b.signed_distance(v(5.1, 5.0)) + 0.08).abs() < 1e-6);
        assert!((b.distance_to_circle(v(5.1, 5.0), 0.15) + 0.23).abs() < 1e-6);

        let c = Footprint::Circle {
            center: v(-2.0, 1.0),
            radius_m: 0.175,
        }
        .prepare()
        .unwrap();
        assert!((c.distance_to_circle(v(-1.0, 1.0), 0.16) - (1.0 - 0.175 - 0.16)).abs() < 1e-6);
        assert!((c.signed_distance(v(-2.0, 1.0)) + 0.175).abs() < 1e-6);

        let l = Footprint::Polygon(l_shape()).prepare().unwrap();
        // In the notch of the L, 1 m from both legs' inner sides.
        assert!((l.signed_distance(v(2.0, 2.0)) - 1.0).abs() < 1e-6);
        assert!((l.signed_distance(v(0.5, 2.0)) + 0.5).abs() < 1e-6);
        assert!((l.signed_distance(v(0.5, 0.5)) + 0.5).abs() < 1e-6);
    }

    #[test]
    fn clearance_agrees_with_parry_distance_and_contact() {
        let fp = Footprint::Box {
            center: v(0.0, 0.0),
            size: v(1.0, 0.5),
            rotation_rad: 0.4,
        };
        let prepared = fp.prepare().unwrap();
        let cuboid = Cuboid::new(Vec2::new(0.5, 0.25));
        let box_pose = ParryPose::rotation(0.4);
        let ball = Ball::new(0.2);
        for (x, y) in [(1.5, 0.3), (-0.2, 1.4), (0.6, 0.1), (0.1, 0.0)] {
            let ball_pose = ParryPose::translation(x as f32, y as f32);
            let ours = prepared.distance_to_circle(v(x, y), 0.2);
            let theirs = query::distance(&box_pose, &cuboid, &ball_pose, &ball)
                .unwrap()
                .distance as f64;
            if ours > 0.0 {
                assert!((ours - theirs).abs() < 1e-5, "{ours} vs {theirs}");
            } else {
                assert_eq!(theirs, 0.0);
                let contact = query::contact(&box_pose, &cuboid, &ball_pose, &ball, 0.0)
                    .unwrap()
                    .unwrap();
                assert!(
                    (ours - contact.dist as f64).abs() < 1e-5,
                    "{ours} vs {}",
                    contact.dist
                );
            }
        }
    }

    #[test]
    fn translation_moves_everything() {
        let f = Footprint::Polygon(u_shape());
        let moved = f.translated(v(10.0, -4.0)).prepare().unwrap();
        let mut prepared = f.prepare().unwrap();
        prepared.translate(v(10.0, -4.0));
        assert_eq!(moved.ring(), prepared.ring());
        assert!((moved.centroid() - prepared.centroid()).length() < 1e-12);
        let probe = v(11.5, -2.0);
        assert!((moved.signed_distance(probe) - prepared.signed_distance(probe)).abs() < 1e-6);
        // In the notch of the U, 0.5 m from both arms.
        assert!((prepared.signed_distance(probe) - 0.5).abs() < 1e-6);
    }
}
