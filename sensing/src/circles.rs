//! Virtual obstacle circles and their grouping (paper §VIII-A).
//!
//! Two circles are one obstacle when the gap between them is narrower than a
//! robot: `dis12 < d + r1 + r2`, `d` the diameter of the robot's
//! circumscribed circle; exactly at the threshold they stay separate.
//! Grouping is transitive (connected components of that relation, by
//! union–find), so it does not depend on the order of the circles, and each
//! group is replaced by the smallest circle enclosing all its members.
//!
//! The smallest enclosing circle of circles is an LP-type problem with
//! bases of at most three circles. [`enclosing_circle`] keeps a basis, adds
//! the most violated circle, and recomputes the basis exactly from the at
//! most four candidates (one, two or three circles internally tangent); the
//! radius grows strictly each step, so it ends on the optimum. Containment
//! is finally made exact by taking the radius as the largest member
//! distance-plus-radius from the chosen centre.

use crate::fov::Pose;
use glam::DVec2;

/// A circle, world or robot frame depending on context.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Circle {
    pub center: DVec2,
    pub radius_m: f64,
}

impl Circle {
    pub fn new(center: DVec2, radius_m: f64) -> Self {
        Self { center, radius_m }
    }

    /// Finite centre and a positive finite radius.
    pub fn is_valid(&self) -> bool {
        self.center.is_finite() && self.radius_m.is_finite() && self.radius_m > 0.0
    }

    /// Gap between the two circles (negative when they overlap).
    pub fn gap_m(&self, other: &Circle) -> f64 {
        self.center.distance(other.center) - self.radius_m - other.radius_m
    }

    /// Whether `other` lies inside this circle, up to `tolerance_m`.
    pub fn encloses(&self, other: &Circle, tolerance_m: f64) -> bool {
        self.center.distance(other.center) + other.radius_m <= self.radius_m + tolerance_m
    }

    /// The circle in the frame of a robot at `pose`: centre relative to the
    /// robot position, rotated by −heading (x ahead, y to the left).
    pub fn to_robot_frame(&self, pose: &Pose) -> Circle {
        Circle::new(pose.to_robot(self.center), self.radius_m)
    }

    /// The inverse of [`Circle::to_robot_frame`].
    pub fn to_world_frame(&self, pose: &Pose) -> Circle {
        Circle::new(pose.to_world(self.center), self.radius_m)
    }
}

/// The paper's grouping condition: `dis12 < d + r1 + r2`.
pub fn should_group(a: &Circle, b: &Circle, robot_diameter_m: f64) -> bool {
    a.center.distance(b.center) < robot_diameter_m + a.radius_m + b.radius_m
}

/// One obstacle after grouping: the enclosing circle and the indices of the
/// input circles it stands for, ascending.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GroupedCircle {
    pub circle: Circle,
    pub members: Vec<usize>,
}

/// The smallest circle enclosing two circles: exact. When one contains the
/// other it is the larger one; otherwise its centre is on the line of centres
/// and its radius `(dis + r1 + r2) / 2`.
pub fn enclosing_circle_of_two(a: &Circle, b: &Circle) -> Circle {
    let d = a.center.distance(b.center);
    if d + b.radius_m <= a.radius_m {
        return *a;
    }
    if d + a.radius_m <= b.radius_m {
        return *b;
    }
    let radius = 0.5 * (d + a.radius_m + b.radius_m);
    let center = a.center + (b.center - a.center) * ((radius - a.radius_m) / d);
    Circle::new(center, radius)
}

/// Circles internally tangent to all three (|c − cᵢ| = R − rᵢ), up to two.
/// Subtracting the squared equations pairwise leaves a linear system for
/// the centre in terms of R, and a quadratic for R. Collinear centres have
/// no three-circle basis (the optimum is then symmetric about the line and
/// fixed by two circles), so they give none.
fn tangent_circles(c: [&Circle; 3]) -> [Option<Circle>; 2] {
    let o = c[0].center;
    let (p2, p3) = (c[1].center - o, c[2].center - o);
    let (r1, r2, r3) = (c[0].radius_m, c[1].radius_m, c[2].radius_m);
    // 2 pᵢ·x − 2 (rᵢ − r1) R = |pᵢ|² − rᵢ² + r1²  for i = 2, 3.
    let det = 4.0 * p2.perp_dot(p3);
    let scale = p2.length_squared() * p3.length_squared();
    if det.abs() <= 1e-12 * 4.0 * scale.sqrt() || det == 0.0 {
        return [None, None];
    }
    let b = DVec2::new(
        p2.length_squared() - r2 * r2 + r1 * r1,
        p3.length_squared() - r3 * r3 + r1 * r1,
    );
    let e = DVec2::new(2.0 * (r2 - r1), 2.0 * (r3 - r1));
    // Solve [2p2; 2p3] x = rhs by Cramer's rule.
    let solve = |rhs: DVec2| {
        DVec2::new(
            (rhs.x * 2.0 * p3.y - rhs.y * 2.0 * p2.y) / det,
            (2.0 * p2.x * rhs.y - 2.0 * p3.x * rhs.x) / det,
        )
    };
    let u = solve(b);
    let v = solve(e);
    // |u + R v|² = (R − r1)².
    let qa = v.length_squared() - 1.0;
    let qb = 2.0 * (u.dot(v) + r1);
    let qc = u.length_squared() - r1 * r1;
    let max_r = r1.max(r2).max(r3);
    let make = |radius: f64| {
        (radius.is_finite() && radius >= max_r).then(|| Circle::new(o + u + v * radius, radius))
    };
    if qa.abs() <= 1e-14 * (qb.abs() + qc.abs()) {
        return [if qb != 0.0 { make(-qc / qb) } else { None }, None];
    }
    let disc = qb * qb - 4.0 * qa * qc;
    if disc < 0.0 {
        return [None, None];
    }
    // Numerically stable roots.
    let q = -0.5 * (qb + qb.signum() * disc.sqrt());
    let (x1, x2) = if q != 0.0 {
        (q / qa, qc / q)
    } else {
        (0.0, 0.0)
    };
    [make(x1), make(x2)]
}

fn excess(c: &Circle, center: DVec2, radius: f64) -> f64 {
    c.center.distance(center) + c.radius_m - radius
}

/// The smallest circle enclosing all `circles`; `None` for an empty slice.
/// Every input circle is inside the result up to rounding (~1e-15
/// relative), and the result is minimal up to the relative tolerance 1e-12
/// used to compare candidates.
///
/// ```
/// use formica_sensing::circles::{Circle, enclosing_circle};
/// use glam::DVec2;
/// let c = enclosing_circle(&[
///     Circle::new(DVec2::new(0.0, 0.0), 0.5),
///     Circle::new(DVec2::new(3.0, 0.0), 1.0),
/// ])
/// .unwrap();
/// assert!((c.radius_m - 2.25).abs() < 1e-12);
/// assert!((c.center - DVec2::new(1.75, 0.0)).length() < 1e-12);
/// ```
pub fn enclosing_circle(circles: &[Circle]) -> Option<Circle> {
    let first = circles.first()?;
    if circles.len() == 1 {
        return Some(*first);
    }
    let extent = circles
        .iter()
        .map(|c| c.center.distance(first.center) + c.radius_m)
        .fold(0.0, f64::max);
    let tol = 1e-12 * extent.max(f64::MIN_POSITIVE);
    // Start from the largest circle.
    let start = (0..circles.len())
        .max_by(|&i, &j| circles[i].radius_m.total_cmp(&circles[j].radius_m))
        .unwrap_or(0);
    let mut basis = [start; 3];
    let mut basis_len = 1;
    let mut best = circles[start];
    // Each step strictly grows the radius over finitely many bases; the cap
    // only guards against rounding cycles.
    let max_steps = 64 + 8 * circles.len();
    for _ in 0..max_steps {
        let (worst, worst_excess) = circles
            .iter()
            .enumerate()
            .map(|(i, c)| (i, excess(c, best.center, best.radius_m)))
            .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
        if worst_excess <= tol {
            break;
        }
        // The new optimum has `worst` in its basis; try it with every subset
        // of the old basis.
        let set: [usize; 4] = [worst, basis[0], basis[1], basis[2]];
        let set = &set[..basis_len + 1];
        let encloses_set = |cand: &Circle| {
            set.iter()
                .all(|&i| excess(&circles[i], cand.center, cand.radius_m) <= tol)
        };
        let mut choice: Option<(Circle, [usize; 3], usize)> = None;
        let mut consider = |cand: Circle, members: [usize; 3], len: usize| {
            if encloses_set(&cand) && choice.is_none_or(|(c, _, _)| cand.radius_m < c.radius_m) {
                choice = Some((cand, members, len));
            }
        };
        consider(circles[worst], [worst; 3], 1);
        for i in 1..set.len() {
            let b = set[i];
            consider(
                enclosing_circle_of_two(&circles[worst], &circles[b]),
                [worst, b, b],
                2,
            );
            for &c in &set[i + 1..] {
                for cand in tangent_circles([&circles[worst], &circles[b], &circles[c]])
                    .into_iter()
                    .flatten()
                {
                    consider(cand, [worst, b, c], 3);
                }
            }
        }
        match choice {
            Some((cand, members, len)) if cand.radius_m > best.radius_m => {
                best = cand;
                basis = members;
                basis_len = len;
            }
            // Rounding: no candidate beats the current circle; stop and let
            // the final pass restore containment.
            _ => break,
        }
    }
    let radius = circles
        .iter()
        .map(|c| c.center.distance(best.center) + c.radius_m)
        .fold(best.radius_m, f64::max);
    Some(Circle::new(best.center, radius))
}

/// Groups `circles` and returns one [`GroupedCircle`] per group, ordered by
/// smallest member. Allocates; a [`Grouper`] reuses its buffers.
pub fn group_circles(circles: &[Circle], robot_diameter_m: f64) -> Vec<GroupedCircle> {
    let mut out = CircleList::default();
    Grouper::default().group_into(circles, robot_diameter_m, &mut out);
    out.into_vec()
}

/// A list of grouped circles that keeps its elements' allocations when
/// cleared, so refilling it each tick does not allocate once warm.
#[derive(Debug, Clone, Default)]
pub struct CircleList {
    items: Vec<GroupedCircle>,
    len: usize,
}

impl CircleList {
    pub fn as_slice(&self) -> &[GroupedCircle] {
        &self.items[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Appends a circle with the given members.
    pub fn push(&mut self, circle: Circle, members: impl IntoIterator<Item = usize>) {
        if self.len == self.items.len() {
            self.items.push(GroupedCircle::default());
        }
        let slot = &mut self.items[self.len];
        slot.circle = circle;
        slot.members.clear();
        slot.members.extend(members);
        self.len += 1;
    }

    /// Replaces the contents with a copy of `other`.
    pub fn copy_from(&mut self, other: &[GroupedCircle]) {
        self.clear();
        for g in other {
            self.push(g.circle, g.members.iter().copied());
        }
    }

    pub fn into_vec(mut self) -> Vec<GroupedCircle> {
        self.items.truncate(self.len);
        self.items
    }
}

/// Reusable scratch space for grouping.
#[derive(Debug, Default)]
pub struct Grouper {
    parent: Vec<usize>,
    order: Vec<usize>,
    members: Vec<Circle>,
}

fn find(parent: &mut [usize], mut i: usize) -> usize {
    while parent[i] != i {
        parent[i] = parent[parent[i]];
        i = parent[i];
    }
    i
}

impl Grouper {
    /// Groups `circles` into `out` (cleared first). Member indices are
    /// indices into `circles`.
    pub fn group_into(&mut self, circles: &[Circle], robot_diameter_m: f64, out: &mut CircleList) {
        out.clear();
        let n = circles.len();
        self.parent.clear();
        self.parent.extend(0..n);
        for i in 0..n {
            for j in (i + 1)..n {
                if should_group(&circles[i], &circles[j], robot_diameter_m) {
                    let (ri, rj) = (find(&mut self.parent, i), find(&mut self.parent, j));
                    // The smaller index becomes the root: groups then come
                    // out ordered by their smallest member.
                    if ri != rj {
                        let (lo, hi) = if ri < rj { (ri, rj) } else { (rj, ri) };
                        self.parent[hi] = lo;
                    }
                }
            }
        }
        for i in 0..n {
            let root = find(&mut self.parent, i);
            self.parent[i] = root;
        }
        // Members grouped by root, each group ascending.
        self.order.clear();
        self.order.extend(0..n);
        let parent = &self.parent;
        self.order.sort_unstable_by_key(|&i| (parent[i], i));
        let mut start = 0;
        while start < n {
            let root = self.parent[self.order[start]];
            let mut end = start;
            while end < n && self.parent[self.order[end]] == root {
                end += 1;
            }
            let group = &self.order[start..end];
            // Sort the member circles by value so the enclosing circle is
            // bit-identical however the input was ordered.
            self.members.clear();
            self.members.extend(group.iter().map(|&i| circles[i]));
            self.members.sort_unstable_by(|a, b| {
                a.center
                    .x
                    .total_cmp(&b.center.x)
                    .then(a.center.y.total_cmp(&b.center.y))
                    .then(a.radius_m.total_cmp(&b.radius_m))
            });
            let circle = enclosing_circle(&self.members).unwrap_or_default();
            out.push(circle, group.iter().copied());
            start = end;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn c(x: f64, y: f64, r: f64) -> Circle {
        Circle::new(DVec2::new(x, y), r)
    }

    #[test]
    fn threshold_is_strict() {
        // dis = 1.0 = d + r1 + r2 exactly: separate.
        let (a, b) = (c(0.0, 0.0, 0.25), c(1.0, 0.0, 0.25));
        assert!(!should_group(&a, &b, 0.5));
        let groups = group_circles(&[a, b], 0.5);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0].members, vec![0]);
        assert_eq!(groups[0].circle, a);
        // Just below: grouped into the circle through both, radius
        // (dis + r1 + r2) / 2.
        let b = c(0.999, 0.0, 0.25);
        let groups = group_circles(&[a, b], 0.5);
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].members, vec![0, 1]);
        assert!((groups[0].circle.radius_m - (0.999 + 0.5) / 2.0).abs() < 1e-15);
        assert!((groups[0].circle.center.x - 0.4995).abs() < 1e-15);
    }

    #[test]
    fn three_circles_group_transitively() {
        // 0–1 and 1–2 are close, 0–2 are not: still one group.
        let circles = [
            c(0.0, 0.0, 0.2),
            c(0.8, 0.0, 0.2),
            c(1.6, 0.0, 0.2),
            c(5.0, 0.0, 0.2),
        ];
        assert!(should_group(&circles[0], &circles[1], 0.5));
        assert!(!should_group(&circles[0], &circles[2], 0.5));
        let groups = group_circles(&circles, 0.5);
        assert_eq!(groups.len(), 2);
        assert_eq!(groups[0].members, vec![0, 1, 2]);
        assert_eq!(groups[1].members, vec![3]);
        let g = groups[0].circle;
        assert!((g.center.x - 0.8).abs() < 1e-12 && g.center.y.abs() < 1e-12);
        assert!((g.radius_m - 1.0).abs() < 1e-12);
        // Reversed order: the same groups, renumbered.
        let mut rev = circles;
        rev.reverse();
        let groups = group_circles(&rev, 0.5);
        assert_eq!(groups[0].members, vec![0]);
        assert_eq!(groups[1].members, vec![1, 2, 3]);
        assert_eq!(groups[1].circle, g);
    }

    #[test]
    fn nested_circles() {
        let big = c(0.0, 0.0, 1.0);
        let small = c(0.3, 0.2, 0.2);
        assert_eq!(enclosing_circle_of_two(&big, &small), big);
        assert_eq!(enclosing_circle_of_two(&small, &big), big);
        assert_eq!(
            enclosing_circle(&[small, big, c(-0.5, 0.0, 0.1)]),
            Some(big)
        );
        // Internally tangent still counts as inside.
        assert_eq!(enclosing_circle_of_two(&big, &c(0.5, 0.0, 0.5)), big);
        // Overlapping circles group even with d = 0.
        let groups = group_circles(&[big, small], 0.0);
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].circle, big);
    }

    #[test]
    fn equilateral_triple_needs_three_supports() {
        let r = 0.1;
        let pts: Vec<Circle> = (0..3)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 3.0;
                Circle::new(DVec2::from_angle(a), r)
            })
            .collect();
        let e = enclosing_circle(&pts).unwrap();
        assert!(e.center.length() < 1e-12);
        assert!((e.radius_m - 1.1).abs() < 1e-12);
        // Different radii: three internally tangent.
        let pts = [c(0.0, 0.0, 0.3), c(2.0, 0.0, 0.1), c(1.0, 1.5, 0.2)];
        let e = enclosing_circle(&pts).unwrap();
        for p in &pts {
            assert!((e.center.distance(p.center) + p.radius_m - e.radius_m).abs() < 1e-9);
        }
    }

    #[test]
    fn frames() {
        let pose = Pose::new(DVec2::new(1.0, 1.0), std::f64::consts::FRAC_PI_2);
        // One metre north of a robot facing north is one metre ahead.
        let local = c(1.0, 2.0, 0.3).to_robot_frame(&pose);
        assert!((local.center - DVec2::new(1.0, 0.0)).length() < 1e-12);
        assert_eq!(local.radius_m, 0.3);
        let back = local.to_world_frame(&pose);
        assert!((back.center - DVec2::new(1.0, 2.0)).length() < 1e-12);
    }

    fn circle_strategy() -> impl Strategy<Value = Circle> {
        (-2.0f64..2.0, -2.0f64..2.0, 0.01f64..0.6).prop_map(|(x, y, r)| c(x, y, r))
    }

    /// max over members of distance + radius, for a trial centre.
    fn cover(circles: &[Circle], p: DVec2) -> f64 {
        circles
            .iter()
            .map(|m| m.center.distance(p) + m.radius_m)
            .fold(0.0, f64::max)
    }

    /// Brute force: every single, pair and triple candidate; the smallest
    /// that covers all.
    fn brute_force(circles: &[Circle]) -> f64 {
        let mut best = f64::INFINITY;
        let n = circles.len();
        let mut try_c = |cand: Circle| {
            if cover(circles, cand.center) <= cand.radius_m + 1e-9 {
                best = best.min(cand.radius_m);
            }
        };
        for i in 0..n {
            try_c(circles[i]);
            for j in i + 1..n {
                try_c(enclosing_circle_of_two(&circles[i], &circles[j]));
                for k in j + 1..n {
                    for cand in tangent_circles([&circles[i], &circles[j], &circles[k]])
                        .into_iter()
                        .flatten()
                    {
                        try_c(cand);
                    }
                }
            }
        }
        best
    }

    /// Independent of the candidate construction: minimise the covering
    /// radius over centres on successively finer grids.
    fn grid_minimum(circles: &[Circle]) -> f64 {
        let mut center = circles.iter().map(|c| c.center).sum::<DVec2>() / circles.len() as f64;
        let mut span = 4.0;
        let mut best = cover(circles, center);
        for _ in 0..40 {
            let mut improved = center;
            for i in -10..=10 {
                for j in -10..=10 {
                    let p = center + DVec2::new(i as f64, j as f64) * (span / 10.0);
                    let f = cover(circles, p);
                    if f < best {
                        best = f;
                        improved = p;
                    }
                }
            }
            center = improved;
            span *= 0.5;
        }
        best
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn members_inside_and_minimal(circles in prop::collection::vec(circle_strategy(), 1..7)) {
            let e = enclosing_circle(&circles).unwrap();
            for m in &circles {
                prop_assert!(e.encloses(m, 1e-9), "{m:?} outside {e:?}");
            }
            let brute = brute_force(&circles);
            prop_assert!(e.radius_m <= brute + 1e-9, "ours {} brute {brute}", e.radius_m);
            let grid = grid_minimum(&circles);
            prop_assert!(e.radius_m <= grid + 1e-9, "ours {} grid {grid}", e.radius_m);
        }

        #[test]
        fn grouping_is_order_independent(
            circles in prop::collection::vec(circle_strategy(), 1..12),
            d in 0.0f64..0.8,
            seed in any::<u64>(),
        ) {
            let groups = group_circles(&circles, d);
            // Shuffle with a seeded Fisher–Yates.
            let mut rng = protocol::rng::Rng::new(seed);
            let mut perm: Vec<usize> = (0..circles.len()).collect();
            for i in (1..perm.len()).rev() {
                perm.swap(i, rng.below(i + 1));
            }
            let shuffled: Vec<Circle> = perm.iter().map(|&i| circles[i]).collect();
            let regrouped = group_circles(&shuffled, d);
            prop_assert_eq!(groups.len(), regrouped.len());
            let mut a: Vec<(Vec<usize>, Circle)> =
                groups.iter().map(|g| (g.members.clone(), g.circle)).collect();
            let mut b: Vec<(Vec<usize>, Circle)> = regrouped
                .iter()
                .map(|g| {
                    let mut m: Vec<usize> = g.members.iter().map(|&i| perm[i]).collect();
                    m.sort_unstable();
                    (m, g.circle)
                })
                .collect();
            a.sort_by(|x, y| x.0.cmp(&y.0));
            b.sort_by(|x, y| x.0.cmp(&y.0));
            prop_assert_eq!(a, b);
            for g in &groups {
                prop_assert!(g.members.windows(2).all(|w| w[0] < w[1]));
                for &m in &g.members {
                    prop_assert!(g.circle.encloses(&circles[m], 1e-9));
                }
            }
            // Different groups are not within grouping distance.
            for (i, g) in groups.iter().enumerate() {
                for h in &groups[i + 1..] {
                    for &x in &g.members {
                        for &y in &h.members {
                            prop_assert!(!should_group(&circles[x], &circles[y], d));
                        }
                    }
                }
            }
        }
    }
}
