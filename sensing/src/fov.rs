//! The camera's field of view: a disc or a sector about the robot heading.
//!
//! As a clip region the field of view is a polygon *inscribed* in the true
//! disc or sector (every vertex on the arc), so nothing clipped by it lies
//! beyond the range; the chord error is at most [`ARC_TOLERANCE_M`]. A sector
//! wider than a half-disc (half-angle > π/2) is not convex, and the clipper
//! only clips against convex polygons, so it is split along the heading into
//! two convex halves that share that edge exactly.

use crate::footprint::{ARC_TOLERANCE_M, MAX_ARC_SEGMENTS, bounds, signed_area};
use glam::DVec2;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Where a robot is and which way it looks (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose {
    pub position: DVec2,
    pub heading_rad: f64,
}

impl Pose {
    pub fn new(position: DVec2, heading_rad: f64) -> Self {
        Self {
            position,
            heading_rad,
        }
    }

    /// Unit vector along the heading.
    pub fn heading(&self) -> DVec2 {
        DVec2::from_angle(self.heading_rad)
    }

    pub fn is_finite(&self) -> bool {
        self.position.is_finite() && self.heading_rad.is_finite()
    }

    /// A world point in the robot frame (x ahead, y to the left).
    pub fn to_robot(&self, world: DVec2) -> DVec2 {
        DVec2::from_angle(-self.heading_rad).rotate(world - self.position)
    }

    /// A robot-frame point in the world frame.
    pub fn to_world(&self, local: DVec2) -> DVec2 {
        self.position + self.heading().rotate(local)
    }
}

/// The region a robot's camera sees, relative to its pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FieldOfView {
    /// Everything within `range_m` (a 360° sensor).
    Disc { range_m: f64 },
    /// Within `range_m` and within `half_angle_rad` either side of the
    /// heading; `half_angle_rad = π` is the disc.
    Sector { range_m: f64, half_angle_rad: f64 },
}

/// Why a field of view is invalid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FovError {
    #[error("range_m must be a positive finite number, got {0}")]
    Range(f64),
    #[error("half_angle_rad must be in (0, π], got {0}")]
    HalfAngle(f64),
}

impl FovError {
    /// The offending field, for error paths such as `fov.range_m`.
    pub fn field(&self) -> &'static str {
        match self {
            Self::Range(_) => "range_m",
            Self::HalfAngle(_) => "half_angle_rad",
        }
    }
}

impl FieldOfView {
    pub fn disc(range_m: f64) -> Result<Self, FovError> {
        let fov = Self::Disc { range_m };
        fov.validate()?;
        Ok(fov)
    }

    pub fn sector(range_m: f64, half_angle_rad: f64) -> Result<Self, FovError> {
        let fov = Self::Sector {
            range_m,
            half_angle_rad,
        };
        fov.validate()?;
        Ok(fov)
    }

    pub fn validate(&self) -> Result<(), FovError> {
        let range = self.range_m();
        if !(range.is_finite() && range > 0.0) {
            return Err(FovError::Range(range));
        }
        if let Self::Sector { half_angle_rad, .. } = *self
            && !(half_angle_rad > 0.0 && half_angle_rad <= PI)
        {
            return Err(FovError::HalfAngle(half_angle_rad));
        }
        Ok(())
    }

    pub fn range_m(&self) -> f64 {
        match *self {
            Self::Disc { range_m } | Self::Sector { range_m, .. } => range_m,
        }
    }

    /// Half-angle about the heading; π for a disc.
    pub fn half_angle_rad(&self) -> f64 {
        match *self {
            Self::Disc { .. } => PI,
            Self::Sector { half_angle_rad, .. } => half_angle_rad,
        }
    }

    /// Area of the true disc or sector, m².
    pub fn area_m2(&self) -> f64 {
        let r = self.range_m();
        self.half_angle_rad() * r * r
    }

    /// Whether `point` is in the true field of view (closed: the range circle
    /// and the sector edges count as inside; so does the robot position).
    pub fn contains(&self, pose: &Pose, point: DVec2) -> bool {
        let d = point - pose.position;
        if d.length_squared() > self.range_m() * self.range_m() {
            return false;
        }
        match *self {
            Self::Disc { .. } => true,
            Self::Sector { half_angle_rad, .. } => {
                if d == DVec2::ZERO || half_angle_rad >= PI {
                    return true;
                }
                let u = pose.heading();
                u.perp_dot(d).atan2(u.dot(d)).abs() <= half_angle_rad
            }
        }
    }

    /// The clip polygon(s) at `pose`. Allocates; a [`ClipRegion`] kept
    /// across ticks and [`ClipRegion::place`]d each tick does not.
    pub fn clip_region(&self, pose: &Pose) -> ClipRegion {
        let mut clip = ClipRegion::new(*self);
        clip.place(pose);
        clip
    }
}

/// Number of chords of an arc of `radius_m` spanning `angle_rad` so that no
/// chord is farther than [`ARC_TOLERANCE_M`] from the arc: a chord spanning θ
/// has sagitta `r (1 − cos(θ/2))`, so `n = ⌈angle / (2 acos(1 − tol/r))⌉`,
/// at least 1 and at most [`MAX_ARC_SEGMENTS`].
pub fn arc_segments(radius_m: f64, angle_rad: f64) -> usize {
    let max_step = 2.0 * (1.0 - ARC_TOLERANCE_M / radius_m).clamp(-1.0, 1.0).acos();
    let n = (angle_rad / max_step).ceil();
    if n.is_finite() {
        (n as usize).clamp(1, MAX_ARC_SEGMENTS)
    } else {
        MAX_ARC_SEGMENTS
    }
}

/// A field of view as convex counter-clockwise polygons in the world frame.
///
/// Built once per field of view ([`ClipRegion::new`]) with the polygon in the
/// robot frame; [`ClipRegion::place`] moves it to a pose in place.
#[derive(Debug, Clone)]
pub struct ClipRegion {
    fov: FieldOfView,
    local_parts: Vec<Vec<DVec2>>,
    local_outline: Vec<DVec2>,
    parts: Vec<Vec<DVec2>>,
    part_bounds: Vec<[DVec2; 2]>,
    outline: Vec<DVec2>,
    bounds: [DVec2; 2],
    origin: DVec2,
    inner_radius_m: Option<f64>,
}

impl ClipRegion {
    /// The clip polygons of `fov` in the robot frame, placed at the origin
    /// heading along +x. `fov` must be valid ([`FieldOfView::validate`]).
    pub fn new(fov: FieldOfView) -> Self {
        let range = fov.range_m();
        let alpha = fov.half_angle_rad();
        let arc = |from: f64, span: f64, n: usize| -> Vec<DVec2> {
            // The end angle is from + span exactly, so the shared heading
            // vertex of two halves is the same point in both.
            (0..=n)
                .map(|k| {
                    let a = if k == n {
                        from + span
                    } else {
                        from + span * k as f64 / n as f64
                    };
                    DVec2::new(range * a.cos(), range * a.sin())
                })
                .collect()
        };
        let (local_parts, local_outline, inner) = if alpha >= PI {
            let n = arc_segments(range, TAU).max(8);
            let ring: Vec<DVec2> = (0..n)
                .map(|k| DVec2::from_angle(TAU * k as f64 / n as f64) * range)
                .collect();
            let inner = range * (PI / n as f64).cos();
            (vec![ring.clone()], ring, Some(inner))
        } else if alpha <= FRAC_PI_2 {
            let n = arc_segments(range, 2.0 * alpha).max(2);
            let mut ring = vec![DVec2::ZERO];
            ring.extend(arc(-alpha, 2.0 * alpha, n));
            (vec![ring.clone()], ring, None)
        } else {
            // Both halves list the shared split edge (robot → heading
            // point) last, so the clipper cuts along it after everything
            // else; the points it creates there are then the same in both.
            let n = arc_segments(range, alpha).max(2);
            let mut right = vec![DVec2::ZERO];
            right.extend(arc(-alpha, alpha, n));
            let mut left = arc(0.0, alpha, n);
            left.push(DVec2::ZERO);
            let mut outline = right.clone();
            outline.extend_from_slice(&left[1..n + 1]);
            (vec![right, left], outline, None)
        };
        let parts = local_parts.clone();
        let outline = local_outline.clone();
        Self {
            fov,
            part_bounds: parts.iter().map(|p| bounds(p)).collect(),
            bounds: bounds(&outline),
            local_parts,
            local_outline,
            parts,
            outline,
            origin: DVec2::ZERO,
            inner_radius_m: inner,
        }
    }

    /// Moves the region to `pose` (no allocation).
    pub fn place(&mut self, pose: &Pose) {
        let rot = pose.heading();
        for ((world, local), b) in self
            .parts
            .iter_mut()
            .zip(&self.local_parts)
            .zip(&mut self.part_bounds)
        {
            for (w, l) in world.iter_mut().zip(local) {
                *w = pose.position + rot.rotate(*l);
            }
            *b = bounds(world);
        }
        for (w, l) in self.outline.iter_mut().zip(&self.local_outline) {
            *w = pose.position + rot.rotate(*l);
        }
        self.bounds = bounds(&self.outline);
        self.origin = pose.position;
    }

    pub fn fov(&self) -> &FieldOfView {
        &self.fov
    }

    /// Convex counter-clockwise parts whose union is the region; two for a
    /// sector with half-angle in (π/2, π).
    pub fn parts(&self) -> &[Vec<DVec2>] {
        &self.parts
    }

    /// Axis-aligned bounds of each part.
    pub fn part_bounds(&self) -> &[[DVec2; 2]] {
        &self.part_bounds
    }

    /// The whole region as one counter-clockwise polygon.
    pub fn outline(&self) -> &[DVec2] {
        &self.outline
    }

    /// The robot position the region is placed at.
    pub fn origin(&self) -> DVec2 {
        self.origin
    }

    pub fn bounds(&self) -> [DVec2; 2] {
        self.bounds
    }

    /// For a disc, the radius of the largest circle about the robot inside
    /// the polygon (the apothem): anything closer is inside without clipping.
    pub fn inner_radius_m(&self) -> Option<f64> {
        self.inner_radius_m
    }

    /// Area of the clip polygon, m² (slightly below the true area).
    pub fn area_m2(&self) -> f64 {
        signed_area(&self.outline)
    }

    /// Whether `point` is in the clip polygon (closed).
    pub fn contains(&self, point: DVec2) -> bool {
        self.parts.iter().any(|part| {
            let n = part.len();
            (0..n).all(|i| {
                let (a, b) = (part[i], part[(i + 1) % n]);
                a == b || (b - a).perp_dot(point - a) >= 0.0
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, h: f64) -> Pose {
        Pose::new(DVec2::new(x, y), h)
    }

    #[test]
    fn validation() {
        assert_eq!(FieldOfView::disc(0.0), Err(FovError::Range(0.0)));
        assert!(FieldOfView::disc(f64::INFINITY).is_err());
        assert_eq!(FieldOfView::sector(2.2, 0.0), Err(FovError::HalfAngle(0.0)));
        assert!(FieldOfView::sector(2.2, PI + 1e-9).is_err());
        assert!(FieldOfView::sector(2.2, PI).is_ok());
        assert!(FieldOfView::sector(2.2, f64::NAN).is_err());
        assert_eq!(FovError::HalfAngle(0.0).field(), "half_angle_rad");
    }

    #[test]
    fn chord_error_within_tolerance() {
        for (r, alpha) in [
            (2.2, PI),
            (2.2, 0.5),
            (0.01, PI),
            (6.0, 2.0),
            (2.2, FRAC_PI_2),
        ] {
            let fov = FieldOfView::Sector {
                range_m: r,
                half_angle_rad: alpha,
            };
            let clip = fov.clip_region(&pose(1.0, 2.0, 0.7));
            let origin = DVec2::new(1.0, 2.0);
            for part in clip.parts() {
                let n = part.len();
                for i in 0..n {
                    let (a, b) = (part[i], part[(i + 1) % n]);
                    let (da, db) = (a.distance(origin), b.distance(origin));
                    assert!(da <= r + 1e-12 && db <= r + 1e-12);
                    // Arc chords: the midpoint is within tolerance of the arc.
                    if (da - r).abs() < 1e-9 && (db - r).abs() < 1e-9 {
                        let sag = r - ((a + b) * 0.5).distance(origin);
                        assert!(sag <= ARC_TOLERANCE_M * (1.0 + 1e-9), "sagitta {sag}");
                    }
                }
            }
            let true_area = fov.area_m2();
            assert!(clip.area_m2() <= true_area);
            assert!(true_area - clip.area_m2() <= 2.0 * alpha * r * ARC_TOLERANCE_M);
        }
        assert_eq!(arc_segments(2.2, TAU), 330);
    }

    #[test]
    fn wide_sector_splits_into_two_convex_halves() {
        let clip = FieldOfView::sector(2.0, 2.5)
            .unwrap()
            .clip_region(&pose(0.0, 0.0, 0.0));
        assert_eq!(clip.parts().len(), 2);
        for part in clip.parts() {
            let n = part.len();
            for i in 0..n {
                let turn = (part[i] - part[(i + n - 1) % n]).perp_dot(part[(i + 1) % n] - part[i]);
                assert!(turn >= -1e-15, "not convex at {i}");
            }
        }
        // The halves share the heading edge exactly.
        assert_eq!(clip.parts()[0].last(), Some(&DVec2::new(2.0, 0.0)));
        assert_eq!(clip.parts()[1][0], DVec2::new(2.0, 0.0));
        assert_eq!(
            clip.outline().len(),
            clip.parts()[0].len() + clip.parts()[1].len() - 2
        );
        let halves: f64 = clip.parts().iter().map(|p| signed_area(p)).sum();
        assert!((halves - clip.area_m2()).abs() < 1e-12);
        // 116° to the left is inside, 174° to the right is not.
        assert!(clip.contains(DVec2::new(-0.5, 1.0)));
        assert!(!clip.contains(DVec2::new(-1.0, -0.1)));
    }

    #[test]
    fn contains_follows_heading_and_edges() {
        let fov = FieldOfView::sector(2.0, PI / 4.0).unwrap();
        let p = pose(1.0, 1.0, FRAC_PI_2);
        assert!(fov.contains(&p, DVec2::new(1.0, 2.9)));
        assert!(!fov.contains(&p, DVec2::new(1.0, 3.1)));
        assert!(!fov.contains(&p, DVec2::new(2.0, 1.0)));
        assert!(fov.contains(&p, DVec2::new(1.0, 1.0)));
        // On the sector edge.
        assert!(fov.contains(&p, DVec2::new(0.5, 1.5 + 1e-12)));
        let clip = fov.clip_region(&p);
        assert!(clip.contains(DVec2::new(1.0, 2.5)));
        assert!(!clip.contains(DVec2::new(1.7, 1.5)));
        let disc = FieldOfView::disc(1.0).unwrap();
        assert!(disc.contains(&p, DVec2::new(1.0, 0.0)));
        assert!(disc.clip_region(&p).inner_radius_m().unwrap() > 1.0 - ARC_TOLERANCE_M);
    }

    #[test]
    fn frames_round_trip() {
        let p = pose(3.0, -1.0, 2.0);
        let w = DVec2::new(0.3, 0.9);
        assert!((p.to_world(p.to_robot(w)) - w).length() < 1e-12);
        let ahead = p.to_world(DVec2::new(1.0, 0.0));
        assert!((p.to_robot(ahead) - DVec2::new(1.0, 0.0)).length() < 1e-12);
    }
}
