//! Visible region: an obstacle footprint clipped by the field of view.
//!
//! Both sides arrive as convex parts: the footprint's convex decomposition
//! ([`PreparedFootprint::parts`]) and the field of view's one or two convex
//! polygons ([`ClipRegion::parts`]). Every footprint part is clipped against
//! every clip part with Sutherland–Hodgman in `f64`, which is exact up to
//! rounding for polygons. Area, centroid and radius follow from the clipped
//! parts directly (the parts tile the region, so their areas and first
//! moments add up), so the reported circle never depends on how the parts are
//! stitched back together.
//!
//! The stitching is only for [`VisibleRegion::pieces`]: clipped parts that
//! share an edge belong to one piece, and the edges they do not share are the
//! piece's outline. For shared edges to match, the clipper computes every
//! new vertex from the *original* segment its edge lies on, with line sides
//! and intersections taken in a canonical orientation (the lexicographically
//! smaller endpoint first), and the two halves of a wide sector cut along
//! their common edge last; where three lines meet at one corner the parts may
//! still differ by a few ulps, so vertices within a nanometre are merged
//! before edges are matched. A non-convex footprint may thus give several
//! pieces, all reported as the visible part of that one obstacle. Should the
//! edges ever fail to close into outlines, the clipped convex parts are
//! reported as the pieces instead (area, centroid and radius are unaffected).
//!
//! parry2d's `convex_polygons_intersection_points` does the same clip in
//! `f32`, and its `polygons_intersection_points` handles non-convex input
//! but returns errors on some degenerate inputs and contains `unreachable!`
//! paths (this workspace aborts on panic); the tests cross-check the areas
//! of this clipper against parry's convex one.

use crate::circles::Circle;
use crate::footprint::{PreparedFootprint, area_and_moment, bounds, bounds_overlap, orient};
use crate::fov::ClipRegion;
use glam::DVec2;

/// Visible regions smaller than this (a 32 µm square) are reported as
/// nothing: a sliver grazing the range circle or a sector edge.
pub const MIN_REGION_AREA_M2: f64 = 1.0e-9;

/// Slack of the distance cull, far above the f32 error of parry2d queries.
const CULL_MARGIN_M: f64 = 1.0e-3;

/// Clipped parts below this area are rounding slivers and are dropped.
const MIN_PART_AREA_M2: f64 = 1.0e-18;

/// The part of one obstacle inside the field of view.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VisibleRegion {
    /// Index of the obstacle in the list given to the detector.
    pub obstacle: usize,
    /// Disjoint counter-clockwise polygons whose union is the visible part
    /// (several when a non-convex footprint is cut by the view).
    pub pieces: Vec<Vec<DVec2>>,
    /// Total area of all pieces, m².
    pub area_m2: f64,
    /// Area centroid of the whole visible part.
    pub centroid: DVec2,
    /// Largest distance from `centroid` to a vertex of the region.
    pub radius_m: f64,
}

impl VisibleRegion {
    /// The virtual circle covering the region (paper §VIII-A).
    pub fn circle(&self) -> Circle {
        Circle::new(self.centroid, self.radius_m)
    }

    /// All vertices of all pieces.
    pub fn vertices(&self) -> impl Iterator<Item = DVec2> + '_ {
        self.pieces.iter().flatten().copied()
    }
}

/// The visible part of `footprint` (obstacle number `obstacle`) inside
/// `clip`, or `None` when it is empty or thinner than
/// [`MIN_REGION_AREA_M2`]. Allocates scratch space; a [`RegionClipper`]
/// reuses it.
///
/// ```
/// use formica_sensing::{footprint::Footprint, fov::{FieldOfView, Pose}, region::visible_region};
/// use glam::DVec2;
/// let square = Footprint::axis_box(DVec2::new(1.0, 0.0), DVec2::new(0.36, 0.36)).prepare().unwrap();
/// let clip = FieldOfView::disc(2.2).unwrap().clip_region(&Pose::default());
/// let region = visible_region(0, &square, &clip).unwrap();
/// assert!((region.radius_m - 0.254558).abs() < 1e-6);
/// assert!((region.area_m2 - 0.1296).abs() < 1e-12);
/// ```
pub fn visible_region(
    obstacle: usize,
    footprint: &PreparedFootprint,
    clip: &ClipRegion,
) -> Option<VisibleRegion> {
    let mut out = VisibleRegion::default();
    RegionClipper::new()
        .clip_into(obstacle, footprint, clip, &mut out)
        .then_some(out)
}

/// A directed line whose side test and intersections are computed from a
/// canonical orientation, so the same line given either way round gives
/// exactly negated sides and identical intersection points.
#[derive(Debug, Clone, Copy)]
struct Line {
    a: DVec2,
    d: DVec2,
    sign: f64,
}

#[inline]
fn lex_le(p: DVec2, q: DVec2) -> bool {
    p.x < q.x || (p.x == q.x && p.y <= q.y)
}

impl Line {
    fn new(a: DVec2, b: DVec2) -> Self {
        if lex_le(a, b) {
            Self {
                a,
                d: b - a,
                sign: 1.0,
            }
        } else {
            Self {
                a: b,
                d: a - b,
                sign: -1.0,
            }
        }
    }

    /// Positive on the left of the line as given.
    #[inline]
    fn side(&self, p: DVec2) -> f64 {
        self.sign * self.d.perp_dot(p - self.a)
    }
}

/// Where segment p–q crosses the line, from the endpoint sides `sp`, `sq`
/// of opposite sign; bit-identical for q–p, and exactly an endpoint whose
/// side is zero.
#[inline]
fn crossing(p: DVec2, sp: f64, q: DVec2, sq: f64) -> DVec2 {
    if sp == 0.0 {
        p
    } else if sq == 0.0 {
        q
    } else if lex_le(p, q) {
        p + (q - p) * (sp / (sp - sq))
    } else {
        q + (p - q) * (sq / (sq - sp))
    }
}

/// Scratch for [`clip_convex`]: the working polygon and, for each of its
/// edges, the original segment it lies on (a subject edge or a clip edge).
#[derive(Debug, Default)]
struct ClipScratch {
    poly: Vec<DVec2>,
    support: Vec<[DVec2; 2]>,
    tmp: Vec<DVec2>,
    tmp_support: Vec<[DVec2; 2]>,
    sides: Vec<f64>,
}

impl ClipScratch {
    fn load(&mut self, subject: &[DVec2]) {
        let n = subject.len();
        self.poly.clear();
        self.poly.extend_from_slice(subject);
        self.support.clear();
        self.support
            .extend((0..n).map(|i| [subject[i], subject[(i + 1) % n]]));
    }
}

/// Sutherland–Hodgman: clips the loaded polygon (here always convex) to the
/// convex counter-clockwise `clip`, keeping points on the boundary.
///
/// Each new vertex is computed from the *original* segment its edge lies on
/// (not from the already clipped edge), so a diagonal shared by two
/// footprint parts, or an edge shared by two sector halves, gets the same
/// intersection points in both parts however they were clipped before.
///
/// `bound` is a circle containing the subject: a clip edge whose half-plane
/// holds that whole circle, with a nanometre to spare, is skipped without
/// looking at the vertices (most of a disc's 330 edges, for a small
/// obstacle); the margin makes the skip agree with the full test.
fn clip_convex(s: &mut ClipScratch, clip: &[DVec2], bound: (DVec2, f64)) {
    let m = clip.len();
    for k in 0..m {
        let (a, b) = (clip[k], clip[(k + 1) % m]);
        if a == b {
            continue;
        }
        let line = Line::new(a, b);
        if line.side(bound.0) > (bound.1 + 1.0e-9) * line.d.length() {
            continue;
        }
        s.sides.clear();
        s.sides.extend(s.poly.iter().map(|p| line.side(*p)));
        if s.sides.iter().all(|x| *x >= 0.0) {
            continue;
        }
        if s.sides.iter().all(|x| *x < 0.0) {
            s.poly.clear();
            return;
        }
        s.tmp.clear();
        s.tmp_support.clear();
        let n = s.poly.len();
        for i in 0..n {
            let j = (i + 1) % n;
            let (p, sp, q, sq) = (s.poly[i], s.sides[i], s.poly[j], s.sides[j]);
            let inside = sp >= 0.0;
            if inside {
                s.tmp.push(p);
                s.tmp_support.push(s.support[i]);
            }
            if inside != (sq >= 0.0) {
                let [sa, sb] = s.support[i];
                let (ssa, ssb) = (line.side(sa), line.side(sb));
                let x = if (ssa >= 0.0) != (ssb >= 0.0) {
                    crossing(sa, ssa, sb, ssb)
                } else {
                    // Rounding put p or q off its segment: use them.
                    crossing(p, sp, q, sq)
                };
                s.tmp.push(x);
                // Leaving: the next edge runs along the clip line; entering:
                // it continues along this edge's segment.
                s.tmp_support
                    .push(if inside { [a, b] } else { s.support[i] });
            }
        }
        std::mem::swap(&mut s.poly, &mut s.tmp);
        std::mem::swap(&mut s.support, &mut s.tmp_support);
        if s.poly.len() < 3 {
            s.poly.clear();
            return;
        }
    }
}

/// Removes consecutive duplicates (cyclically).
fn dedup_ring(ring: &mut Vec<DVec2>) {
    ring.dedup();
    while ring.len() > 1 && ring.first() == ring.last() {
        ring.pop();
    }
}

const MERGE_DISTANCE_M: f64 = 1.0e-12;

/// Vertices of clipped parts closer than this are one vertex when the parts
/// are stitched into pieces (rounding at three-line corners is far below).
const CLUSTER_DISTANCE_M: f64 = 1.0e-9;

/// Removes duplicate and collinear vertices from an outline. A vertex is
/// collinear when the turn there is below 1e-12 of the product of the two
/// edge lengths (an angle below 1e-12 rad); dropping it moves the outline by
/// less than a nanometre and never changes the farthest vertex.
fn simplify_ring(ring: &mut Vec<DVec2>) {
    // Points within a picometre of their predecessor are rounding twins
    // (a vertex a hair off a clip line, clipped to itself).
    ring.dedup_by(|b, a| a.distance_squared(*b) <= MERGE_DISTANCE_M * MERGE_DISTANCE_M);
    while ring.len() > 1
        && ring[0].distance_squared(ring[ring.len() - 1]) <= MERGE_DISTANCE_M * MERGE_DISTANCE_M
    {
        ring.pop();
    }
    let mut changed = true;
    while changed && ring.len() >= 3 {
        changed = false;
        let n = ring.len();
        for i in 0..n {
            let (a, b, c) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
            let (e1, e2) = (b - a, c - b);
            if orient(a, b, c).abs() <= 1e-12 * e1.length() * e2.length() && e1.dot(e2) > 0.0 {
                ring.remove(i);
                changed = true;
                break;
            }
        }
    }
}

#[inline]
fn point_key(p: DVec2) -> [u64; 2] {
    // `+ 0.0` turns −0.0 into +0.0 so equal points have equal keys.
    [(p.x + 0.0).to_bits(), (p.y + 0.0).to_bits()]
}

/// A directed edge of a clipped part, keyed by its undirected endpoints.
#[derive(Debug, Clone, Copy)]
struct Edge {
    key: [u64; 4],
    forward: bool,
    part: usize,
    a: DVec2,
    b: DVec2,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

/// Reusable scratch space for clipping; keep one per detector.
#[derive(Debug, Default)]
pub struct RegionClipper {
    scratch: ClipScratch,
    points: Vec<DVec2>,
    ranges: Vec<(usize, usize)>,
    edges: Vec<Edge>,
    boundary: Vec<Edge>,
    used: Vec<bool>,
    parent: Vec<usize>,
    ring: Vec<DVec2>,
    order: Vec<usize>,
    rep: Vec<usize>,
    snapped: Vec<DVec2>,
}

impl RegionClipper {
    pub fn new() -> Self {
        Self::default()
    }

    /// Clips `footprint` to `clip` into `out` (reusing its allocations);
    /// `false`, with `out` unspecified, when nothing is visible.
    pub fn clip_into(
        &mut self,
        obstacle: usize,
        footprint: &PreparedFootprint,
        clip: &ClipRegion,
        out: &mut VisibleRegion,
    ) -> bool {
        if !bounds_overlap(&footprint.bounds(), &clip.bounds()) {
            return false;
        }
        // parry2d's point query on the true footprint: an obstacle farther
        // than the range is invisible even where the boxes overlap (the
        // corners of a disc's box). The margin dwarfs its f32 error.
        if footprint.signed_distance(clip.origin()) > clip.fov().range_m() + CULL_MARGIN_M {
            return false;
        }
        self.points.clear();
        self.ranges.clear();
        let origin = clip.origin();
        let inner_sq = clip.inner_radius_m().map(|r| r * r);
        for part in footprint.parts() {
            let part_bounds = bounds(part);
            let center = (part_bounds[0] + part_bounds[1]) * 0.5;
            let reach = part
                .iter()
                .map(|v| v.distance_squared(center))
                .fold(0.0, f64::max)
                .sqrt();
            let inside_inner = inner_sq
                .is_some_and(|r2| part.iter().all(|v| (*v - origin).length_squared() <= r2));
            for (clip_part, clip_bounds) in clip.parts().iter().zip(clip.part_bounds()) {
                if !inside_inner && !bounds_overlap(&part_bounds, clip_bounds) {
                    continue;
                }
                let work = &mut self.scratch;
                work.load(part);
                if !inside_inner {
                    clip_convex(work, clip_part, (center, reach));
                    dedup_ring(&mut work.poly);
                }
                if work.poly.len() < 3 {
                    continue;
                }
                let (area, _) = area_and_moment(&work.poly, origin);
                if area.abs() < MIN_PART_AREA_M2 {
                    continue;
                }
                let start = self.points.len();
                self.points.extend_from_slice(&work.poly);
                self.ranges.push((start, self.points.len()));
            }
        }
        // Area and centroid from the parts, relative to the robot position
        // (small coordinates, better precision).
        let mut area = 0.0;
        let mut moment = DVec2::ZERO;
        for &(s, e) in &self.ranges {
            let (a, m) = area_and_moment(&self.points[s..e], origin);
            area += a;
            moment += m;
        }
        // Written so that a NaN area (non-finite input) is also rejected.
        if area.is_nan() || area < MIN_REGION_AREA_M2 {
            return false;
        }
        let centroid = origin + moment / area;
        let radius = self
            .points
            .iter()
            .map(|p| p.distance_squared(centroid))
            .fold(0.0, f64::max)
            .sqrt();
        out.obstacle = obstacle;
        out.area_m2 = area;
        out.centroid = centroid;
        out.radius_m = radius;
        self.stitch(&mut out.pieces);
        true
    }

    /// Joins the clipped parts into pieces (see the module docs).
    fn stitch(&mut self, pieces: &mut Vec<Vec<DVec2>>) {
        let mut count = 0;
        if self.ranges.len() == 1 {
            let (s, e) = self.ranges[0];
            self.ring.clear();
            self.ring.extend_from_slice(&self.points[s..e]);
            simplify_ring(&mut self.ring);
            push_piece(pieces, &mut count, &self.ring);
            pieces.truncate(count);
            return;
        }
        self.cluster_points();
        self.edges.clear();
        for (part, &(s, e)) in self.ranges.iter().enumerate() {
            let ring = &self.snapped[s..e];
            for i in 0..ring.len() {
                let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
                let (ka, kb) = (point_key(a), point_key(b));
                if ka == kb {
                    continue;
                }
                let forward = ka <= kb;
                let key = if forward {
                    [ka[0], ka[1], kb[0], kb[1]]
                } else {
                    [kb[0], kb[1], ka[0], ka[1]]
                };
                self.edges.push(Edge {
                    key,
                    forward,
                    part,
                    a,
                    b,
                });
            }
        }
        self.edges
            .sort_unstable_by(|x, y| x.key.cmp(&y.key).then(x.forward.cmp(&y.forward)));
        self.parent.clear();
        self.parent.extend(0..self.ranges.len());
        self.boundary.clear();
        // Within a run of equal undirected edges (sorted backward first),
        // pair each backward copy with a forward one: those are interior.
        let mut i = 0;
        while i < self.edges.len() {
            let mut j = i;
            while j < self.edges.len() && self.edges[j].key == self.edges[i].key {
                j += 1;
            }
            let back = self.edges[i..j].iter().filter(|e| !e.forward).count();
            let fwd = (j - i) - back;
            let paired = back.min(fwd);
            for k in 0..paired {
                let (x, y) = (self.edges[i + k].part, self.edges[i + back + k].part);
                let (rx, ry) = (find(&mut self.parent, x), find(&mut self.parent, y));
                self.parent[rx] = ry;
            }
            self.boundary
                .extend_from_slice(&self.edges[i + paired..i + back]);
            self.boundary
                .extend_from_slice(&self.edges[i + back + paired..j]);
            i = j;
        }
        // Group boundary edges by component, then by start point.
        for e in 0..self.boundary.len() {
            let root = find(&mut self.parent, self.boundary[e].part);
            self.boundary[e].part = root;
        }
        self.boundary.sort_unstable_by(|x, y| {
            x.part
                .cmp(&y.part)
                .then_with(|| point_key(x.a).cmp(&point_key(y.a)))
        });
        self.used.clear();
        self.used.resize(self.boundary.len(), false);
        let mut comp_start = 0;
        while comp_start < self.boundary.len() {
            let comp = self.boundary[comp_start].part;
            let mut comp_end = comp_start;
            while comp_end < self.boundary.len() && self.boundary[comp_end].part == comp {
                comp_end += 1;
            }
            let before = count;
            if !self.trace_component(comp_start, comp_end, pieces, &mut count) {
                // Should not happen: fall back to the component's clipped
                // parts as pieces (area and centroid are unaffected).
                count = before;
                for part in 0..self.ranges.len() {
                    if find(&mut self.parent, part) == comp {
                        let (s, e) = self.ranges[part];
                        self.ring.clear();
                        self.ring.extend_from_slice(&self.points[s..e]);
                        simplify_ring(&mut self.ring);
                        push_piece(pieces, &mut count, &self.ring);
                    }
                }
            }
            comp_start = comp_end;
        }
        pieces.truncate(count);
    }

    /// Replaces every clipped vertex by the first vertex (in x order) within
    /// [`CLUSTER_DISTANCE_M`] of it, into `snapped`. Where three or more
    /// lines meet (a footprint vertex on a sector edge at the robot
    /// position, say), the two parts on either side of an edge can compute
    /// that corner a few ulps apart; clustering makes their shared edges
    /// identical again.
    fn cluster_points(&mut self) {
        let n = self.points.len();
        self.order.clear();
        self.order.extend(0..n);
        let points = &self.points;
        self.order.sort_unstable_by(|&i, &j| {
            points[i]
                .x
                .total_cmp(&points[j].x)
                .then(points[i].y.total_cmp(&points[j].y))
        });
        self.rep.clear();
        self.rep.resize(n, usize::MAX);
        for k in 0..n {
            let i = self.order[k];
            let p = points[i];
            let mut rep = i;
            for &j in self.order[..k].iter().rev() {
                if points[j].x < p.x - CLUSTER_DISTANCE_M {
                    break;
                }
                if self.rep[j] == j
                    && points[j].distance_squared(p) <= CLUSTER_DISTANCE_M * CLUSTER_DISTANCE_M
                {
                    rep = j;
                    break;
                }
            }
            self.rep[i] = rep;
        }
        self.snapped.clear();
        self.snapped.extend(self.rep.iter().map(|&r| points[r]));
    }

    /// Chains the boundary edges `lo..hi` of one component into closed
    /// outlines; `false` if they do not close or one winds clockwise.
    fn trace_component(
        &mut self,
        lo: usize,
        hi: usize,
        pieces: &mut Vec<Vec<DVec2>>,
        count: &mut usize,
    ) -> bool {
        let mut start = lo;
        loop {
            while start < hi && self.used[start] {
                start += 1;
            }
            if start == hi {
                return true;
            }
            self.ring.clear();
            let first_key = point_key(self.boundary[start].a);
            let mut cur = start;
            for _ in 0..=(hi - lo) {
                self.used[cur] = true;
                self.ring.push(self.boundary[cur].a);
                let end_key = point_key(self.boundary[cur].b);
                if end_key == first_key {
                    break;
                }
                let slice = &self.boundary[lo..hi];
                let at = slice.partition_point(|e| point_key(e.a) < end_key);
                let next = (lo + at..hi)
                    .take_while(|&k| point_key(self.boundary[k].a) == end_key)
                    .find(|&k| !self.used[k]);
                match next {
                    Some(k) => cur = k,
                    None => return false,
                }
            }
            if point_key(self.boundary[cur].b) != first_key {
                return false;
            }
            simplify_ring(&mut self.ring);
            if self.ring.len() < 3 {
                continue;
            }
            let (area, _) = area_and_moment(&self.ring, self.ring[0]);
            if area < 0.0 {
                return false;
            }
            if area >= MIN_PART_AREA_M2 {
                push_piece(pieces, count, &self.ring);
            }
        }
    }
}

/// Writes `ring` as piece number `count`, reusing an existing allocation.
fn push_piece(pieces: &mut Vec<Vec<DVec2>>, count: &mut usize, ring: &[DVec2]) {
    if ring.len() < 3 {
        return;
    }
    if let Some(slot) = pieces.get_mut(*count) {
        slot.clear();
        slot.extend_from_slice(ring);
    } else {
        pieces.push(ring.to_vec());
    }
    *count += 1;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::footprint::{Footprint, signed_area};
    use crate::fov::{FieldOfView, Pose};
    use parry2d::transformation::convex_polygons_intersection_points;
    use proptest::prelude::*;
    use protocol::rng::Rng;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

    fn v(x: f64, y: f64) -> DVec2 {
        DVec2::new(x, y)
    }

    fn region(f: &Footprint, fov: FieldOfView, pose: Pose) -> Option<VisibleRegion> {
        visible_region(0, &f.prepare().unwrap(), &fov.clip_region(&pose))
    }

    fn disc(r: f64) -> FieldOfView {
        FieldOfView::disc(r).unwrap()
    }

    #[test]
    fn fully_visible_square_known_answer() {
        let f = Footprint::axis_box(v(1.0, 0.5), v(0.36, 0.36));
        let r = region(&f, disc(2.2), Pose::default()).unwrap();
        assert!((r.radius_m - 0.254_558).abs() < 1e-6, "{}", r.radius_m);
        assert!((r.radius_m - 0.18 * 2f64.sqrt()).abs() < 1e-12);
        assert!((r.area_m2 - 0.1296).abs() < 1e-12);
        assert!((r.centroid - v(1.0, 0.5)).length() < 1e-12);
        assert_eq!(r.pieces.len(), 1);
        assert_eq!(r.pieces[0].len(), 4);
    }

    #[test]
    fn obstacle_straight_ahead_is_symmetric() {
        let f = Footprint::axis_box(v(0.0, 2.1), v(0.36, 0.36));
        let pose = Pose::new(v(0.0, 0.0), FRAC_PI_2);
        let r = region(&f, FieldOfView::sector(2.2, 0.5).unwrap(), pose).unwrap();
        // Cut by the range arc at 2.2 m: the visible part is below y ≈ 2.2.
        assert!(r.centroid.x.abs() < 1e-9, "{}", r.centroid);
        assert!(
            r.area_m2 < 0.1296 && r.area_m2 > 0.36 * 0.2,
            "{}",
            r.area_m2
        );
        for p in r.vertices() {
            assert!(p.length() <= 2.2 + 1e-12);
        }
    }

    #[test]
    fn partly_outside_range() {
        // A 1 m square from x = 1 to 2 against a 1.5 m disc: the visible part
        // is bounded by the range arc; its area is
        // ∫_{−0.5}^{0.5} (√(2.25 − y²) − 1) dy = 0.5·√2 + 2.25·asin(1/3) − 1.
        let f = Footprint::axis_box(v(1.5, 0.0), v(1.0, 1.0));
        let r = region(&f, disc(1.5), Pose::default()).unwrap();
        let exact = 0.5 * 2f64.sqrt() + 2.25 * (1.0f64 / 3.0).asin() - 1.0;
        assert!(r.area_m2 <= exact);
        assert!(exact - r.area_m2 < 2e-4, "{} vs {exact}", r.area_m2);
        for p in r.vertices() {
            assert!(p.length() <= 1.5 + 1e-12);
        }
        assert_eq!(r.pieces.len(), 1);
    }

    /// Composite Simpson rule.
    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64) -> f64 {
        let n = 2000;
        let h = (b - a) / n as f64;
        let mut sum = f(a) + f(b);
        for i in 1..n {
            sum += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        sum * h / 3.0
    }

    #[test]
    fn sector_edge_cuts_a_box_exactly() {
        // Sector of half-angle π/4 about +x: the upper edge is y = x.
        let f = Footprint::Box {
            center: v(0.75, 0.5),
            size: v(0.5, 0.5),
            rotation_rad: 0.0,
        };
        let r = region(
            &f,
            FieldOfView::sector(2.2, FRAC_PI_4).unwrap(),
            Pose::default(),
        )
        .unwrap();
        assert!((r.area_m2 - 0.21875).abs() < 1e-12, "{}", r.area_m2);
        for p in r.vertices() {
            assert!(p.y <= p.x + 1e-12);
        }
    }

    #[test]
    fn empty_and_sliver_regions_are_none() {
        let far = Footprint::axis_box(v(5.0, 0.0), v(0.36, 0.36));
        assert!(region(&far, disc(2.2), Pose::default()).is_none());
        // Behind a narrow sector.
        let behind = Footprint::axis_box(v(-1.0, 0.0), v(0.36, 0.36));
        assert!(
            region(
                &behind,
                FieldOfView::sector(2.2, 0.6).unwrap(),
                Pose::default()
            )
            .is_none()
        );
        // Touching the range polygon at its vertex straight ahead.
        let touching = Footprint::axis_box(v(2.2 + 0.18, 0.0), v(0.36, 0.36));
        assert!(region(&touching, disc(2.2), Pose::default()).is_none());
        // A box reaching 1 nm across the sector edge: a 2e-11 m² sliver.
        let alpha: f64 = 0.5;
        let edge_point = v(1.0, alpha.tan());
        let sliver = Footprint::Box {
            center: edge_point + DVec2::from_angle(alpha + FRAC_PI_2) * (0.05 - 1e-9),
            size: v(0.02, 0.1),
            rotation_rad: alpha,
        };
        assert!(
            region(
                &sliver,
                FieldOfView::sector(2.2, alpha).unwrap(),
                Pose::default()
            )
            .is_none()
        );
    }

    #[test]
    fn robot_inside_footprint() {
        let f = Footprint::axis_box(v(0.0, 0.0), v(1.0, 1.0));
        let r = region(&f, disc(2.2), Pose::new(v(0.1, 0.0), 0.3)).unwrap();
        assert!((r.area_m2 - 1.0).abs() < 1e-12);
        let r = region(&f, FieldOfView::sector(2.2, 0.5).unwrap(), Pose::default()).unwrap();
        // The wedge |θ| ≤ 0.5 of the square: two triangles 0.5 · 0.5 · tan 0.5.
        assert!((r.area_m2 - 0.5 * 0.5 * 0.5f64.tan()).abs() < 1e-12);
        assert!(r.centroid.y.abs() < 1e-12 && r.centroid.x > 0.0);
    }

    #[test]
    fn u_shape_gives_two_pieces() {
        let u = Footprint::Polygon(vec![
            v(0.0, 0.0),
            v(3.0, 0.0),
            v(3.0, 3.0),
            v(2.0, 3.0),
            v(2.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 3.0),
            v(0.0, 3.0),
        ]);
        // Looking down at the tips of the arms from above the notch.
        let pose = Pose::new(v(1.5, 5.0), -FRAC_PI_2);
        let r = region(&u, disc(3.0), pose).unwrap();
        assert_eq!(r.pieces.len(), 2, "{:?}", r.pieces);
        let a0 = signed_area(&r.pieces[0]);
        let a1 = signed_area(&r.pieces[1]);
        assert!(a0 > 0.0 && a1 > 0.0);
        assert!((a0 - a1).abs() < 1e-6, "{a0} vs {a1}");
        assert!((a0 + a1 - r.area_m2).abs() < 1e-12);
        assert!((r.centroid.x - 1.5).abs() < 1e-9);
        // Each arm tip: ∫ over the arm's width of (√(9 − (x − 1.5)²) − 2) dx.
        let arm = simpson(|x| (9.0 - (x - 1.5) * (x - 1.5)).sqrt() - 2.0, 0.0, 1.0);
        assert!(
            (a0 - arm).abs() < 1e-4 && (a1 - arm).abs() < 1e-4,
            "{a0} {a1} vs {arm}"
        );
        // The same U seen whole is one piece with the original 8 corners.
        let whole = region(&u, disc(10.0), pose).unwrap();
        assert_eq!(whole.pieces.len(), 1);
        assert_eq!(whole.pieces[0].len(), 8);
        assert!((whole.area_m2 - 7.0).abs() < 1e-12);
    }

    #[test]
    fn l_shape_seen_from_its_notch_gives_two_pieces() {
        let l = Footprint::Polygon(vec![
            v(0.0, 0.0),
            v(3.0, 0.0),
            v(3.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 3.0),
            v(0.0, 3.0),
        ]);
        let r = region(&l, disc(1.2), Pose::new(v(2.0, 2.0), 0.0)).unwrap();
        assert_eq!(r.pieces.len(), 2);
        // Symmetric about y = x.
        assert!((r.centroid.x - r.centroid.y).abs() < 1e-9);
        let whole = region(&l, disc(10.0), Pose::new(v(2.0, 2.0), 0.0)).unwrap();
        assert_eq!(whole.pieces.len(), 1);
        assert_eq!(whole.pieces[0].len(), 6);
        assert!(
            (whole.radius_m
                - whole
                    .centroid
                    .distance(v(3.0, 0.0))
                    .max(whole.centroid.distance(v(0.0, 3.0))))
            .abs()
                < 1e-12
        );
    }

    #[test]
    fn wide_sector_split_does_not_split_the_region() {
        let f = Footprint::axis_box(v(0.0, 1.0), v(0.6, 0.4));
        // Heading +y puts the split line through the box.
        let r = region(
            &f,
            FieldOfView::sector(2.2, 2.0).unwrap(),
            Pose::new(v(0.0, 0.0), FRAC_PI_2),
        )
        .unwrap();
        assert_eq!(r.pieces.len(), 1, "{:?}", r.pieces);
        assert!((r.area_m2 - 0.24).abs() < 1e-12);
        assert!(r.pieces[0].len() == 4, "{:?}", r.pieces[0]);
    }

    #[test]
    fn circle_obstacle_radius_within_tolerance() {
        let f = Footprint::Circle {
            center: v(1.0, 1.0),
            radius_m: 0.175,
        };
        let r = region(&f, disc(2.2), Pose::default()).unwrap();
        assert!(r.radius_m >= 0.175 && r.radius_m - 0.175 <= 1e-4);
        assert!((r.centroid - v(1.0, 1.0)).length() < 1e-12);
        assert!((r.area_m2 - PI * 0.175 * 0.175).abs() < 2.0 * PI * 0.175 * 1e-4);
    }

    #[test]
    fn matches_parry_convex_intersection() {
        let mut rng = Rng::new(11);
        for _ in 0..50 {
            let center = v(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
            let poly = random_convex(&mut rng, 8, center, 1.0);
            let Ok(f) = Footprint::Polygon(poly).prepare() else {
                continue;
            };
            let fov = FieldOfView::sector(1.5, rng.uniform(0.2, 1.5)).unwrap();
            let clip = fov.clip_region(&Pose::new(v(0.0, 0.0), rng.uniform(-PI, PI)));
            let ours = visible_region(0, &f, &clip).map_or(0.0, |r| r.area_m2);
            let a: Vec<glam::Vec2> = f.ring().iter().map(|p| p.as_vec2()).collect();
            let b: Vec<glam::Vec2> = clip.outline().iter().map(|p| p.as_vec2()).collect();
            let mut out = Vec::new();
            convex_polygons_intersection_points(&a, &b, &mut out);
            let pts: Vec<DVec2> = out.iter().map(|p| p.as_dvec2()).collect();
            let theirs = if pts.len() >= 3 {
                signed_area(&pts).abs()
            } else {
                0.0
            };
            assert!((ours - theirs).abs() < 1e-5, "{ours} vs parry {theirs}");
        }
    }

    /// Convex hull of random points around `center`.
    fn random_convex(rng: &mut Rng, n: usize, center: DVec2, size: f64) -> Vec<DVec2> {
        let mut pts: Vec<DVec2> = (0..n)
            .map(|_| center + v(rng.uniform(-size, size), rng.uniform(-size, size)))
            .collect();
        convex_hull(&mut pts)
    }

    fn convex_hull(pts: &mut [DVec2]) -> Vec<DVec2> {
        pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        let mut hull: Vec<DVec2> = Vec::new();
        for pass in 0..2 {
            let start = hull.len();
            let iter: Box<dyn Iterator<Item = &DVec2>> = if pass == 0 {
                Box::new(pts.iter())
            } else {
                Box::new(pts.iter().rev())
            };
            for &p in iter {
                while hull.len() >= start + 2
                    && orient(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
                {
                    hull.pop();
                }
                hull.push(p);
            }
            hull.pop();
        }
        hull
    }

    fn fov_strategy() -> impl Strategy<Value = FieldOfView> {
        prop_oneof![
            (0.5f64..3.0).prop_map(|r| FieldOfView::disc(r).unwrap()),
            (0.5f64..3.0, 0.05f64..=PI).prop_map(|(r, a)| FieldOfView::sector(r, a).unwrap()),
        ]
    }

    fn footprint_strategy() -> impl Strategy<Value = Footprint> {
        prop_oneof![
            (
                -3.0f64..3.0,
                -3.0f64..3.0,
                0.05f64..1.5,
                0.05f64..1.5,
                -PI..PI
            )
                .prop_map(|(x, y, w, h, rot)| Footprint::Box {
                    center: v(x, y),
                    size: v(w, h),
                    rotation_rad: rot
                }),
            (-3.0f64..3.0, -3.0f64..3.0, 0.02f64..1.0).prop_map(|(x, y, r)| Footprint::Circle {
                center: v(x, y),
                radius_m: r
            }),
            (-3.0f64..3.0, -3.0f64..3.0, 0.2f64..2.0, -PI..PI).prop_map(|(x, y, s, rot)| {
                // A U of size s, rotated.
                let rot = DVec2::from_angle(rot);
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
                Footprint::Polygon(
                    u.iter()
                        .map(|(a, b)| v(x, y) + rot.rotate(v(*a - 1.5, *b - 1.5) * (s / 3.0)))
                        .collect(),
                )
            }),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn nothing_beyond_range_or_outside_the_sector(
            fov in fov_strategy(),
            f in footprint_strategy(),
            heading in -PI..PI,
        ) {
            let pose = Pose::new(v(0.2, -0.1), heading);
            if let Some(r) = region(&f, fov, pose) {
                let range = fov.range_m();
                let u = pose.heading();
                for p in r.vertices() {
                    let d = p - pose.position;
                    prop_assert!(d.length() <= range + 1e-9, "vertex at {}", d.length());
                    if d.length() > 1e-9 {
                        let angle = u.perp_dot(d).atan2(u.dot(d)).abs();
                        prop_assert!(angle <= fov.half_angle_rad() + 1e-9, "angle {angle}");
                    }
                }
                prop_assert!(r.area_m2 >= MIN_REGION_AREA_M2);
                let prepared = f.prepare().unwrap();
                prop_assert!(r.area_m2 <= prepared.area_m2() * (1.0 + 1e-12) + 1e-15);
                prop_assert!(r.area_m2 <= fov.area_m2());
                let pieces: f64 = r.pieces.iter().map(|p| signed_area(p)).sum();
                prop_assert!((pieces - r.area_m2).abs() < 1e-9, "pieces {pieces} vs {}", r.area_m2);
                let far = r.vertices().map(|p| p.distance(r.centroid)).fold(0.0, f64::max);
                prop_assert!((far - r.radius_m).abs() < 1e-12);
            }
        }

        #[test]
        fn non_convex_pieces_are_disjoint_outlines(
            seed in 0u64..1_000_000,
            fov in fov_strategy(),
            heading in -PI..PI,
        ) {
            // A random star-shaped polygon (vertices at increasing angles
            // about a centre): simple, usually far from convex.
            let mut rng = Rng::new(seed);
            let n = 5 + rng.below(12);
            let center = v(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5));
            let mut angles: Vec<f64> = (0..n).map(|_| rng.uniform(0.0, 2.0 * PI)).collect();
            angles.sort_by(f64::total_cmp);
            let poly: Vec<DVec2> = angles
                .iter()
                .map(|&a| center + DVec2::from_angle(a) * rng.uniform(0.2, 1.5))
                .collect();
            let Ok(f) = Footprint::Polygon(poly).prepare() else { return Ok(()); };
            let pose = Pose::new(DVec2::ZERO, heading);
            let Some(r) = visible_region(0, &f, &fov.clip_region(&pose)) else { return Ok(()); };
            let mut total = 0.0;
            for piece in &r.pieces {
                let a = signed_area(piece);
                prop_assert!(a > 0.0);
                total += a;
            }
            prop_assert!((total - r.area_m2).abs() < 1e-9 * (1.0 + r.area_m2));
            // Stitched pieces never share an edge (the fallback to convex
            // parts would).
            let mut edges = std::collections::HashSet::new();
            for piece in &r.pieces {
                for i in 0..piece.len() {
                    let (a, b) = (piece[i], piece[(i + 1) % piece.len()]);
                    edges.insert((point_key(a), point_key(b)));
                }
            }
            for piece in &r.pieces {
                for i in 0..piece.len() {
                    let (a, b) = (piece[i], piece[(i + 1) % piece.len()]);
                    prop_assert!(!edges.contains(&(point_key(b), point_key(a))), "shared edge {a} {b}");
                }
            }
        }

        #[test]
        fn convex_region_area_matches_a_grid_estimate(
            seed in 0u64..1_000_000,
            fov in fov_strategy(),
            heading in -PI..PI,
        ) {
            let mut rng = Rng::new(seed);
            let center = v(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5));
            let poly = random_convex(&mut rng, 7, center, 0.6);
            let Ok(f) = Footprint::Polygon(poly.clone()).prepare() else { return Ok(()); };
            let pose = Pose::new(DVec2::ZERO, heading);
            let ours = visible_region(0, &f, &fov.clip_region(&pose)).map_or(0.0, |r| r.area_m2);
            // Midpoint grid over the polygon's bounds, 400 × 400 cells.
            let [lo, hi] = f.bounds();
            let n = 400;
            let h = (hi - lo) / n as f64;
            let mut count = 0usize;
            for i in 0..n {
                for j in 0..n {
                    let p = lo + v((i as f64 + 0.5) * h.x, (j as f64 + 0.5) * h.y);
                    if crate::footprint::point_in_polygon(f.ring(), p) && fov.contains(&pose, p) {
                        count += 1;
                    }
                }
            }
            let estimate = count as f64 * h.x * h.y;
            // Only cells cut by a boundary can be miscounted; along a boundary
            // of length L the count is off by at most L·|h|/2 (an
            // axis-aligned edge at the worst offset). Add the chord error.
            let ring = f.ring();
            let poly_perimeter: f64 =
                (0..ring.len()).map(|i| ring[i].distance(ring[(i + 1) % ring.len()])).sum();
            let range = fov.range_m();
            let fov_perimeter = 2.0 * range + 2.0 * fov.half_angle_rad() * range;
            let tol = 0.5 * (poly_perimeter + fov_perimeter) * h.length() + 1e-4 * fov_perimeter;
            prop_assert!((ours - estimate).abs() <= tol, "ours {ours} grid {estimate} tol {tol}");
        }
    }
}
