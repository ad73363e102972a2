//! Obstacle sensing for formica (paper §VIII-A): what each robot's camera
//! sees of the obstacles, as virtual circles.
//!
//! Data flow, one robot, one tick:
//!
//! 1. [`footprint`]: each obstacle's footprint, validated and prepared once
//!    (outline polygon, convex parts, parry2d shape for clearance).
//! 2. [`fov`]: the field of view (disc or sector) placed at the robot pose as
//!    convex clip polygon(s) inscribed in the true arc.
//! 3. [`region`]: footprint ∩ field of view → [`region::VisibleRegion`]
//!    with its area centroid and the largest centroid-to-vertex distance:
//!    the obstacle's virtual circle.
//! 4. [`circles`]: circles closer than a robot diameter are grouped (union
//!    over any number) into the smallest circle enclosing them.
//! 5. [`detector`]: the per-tick step that runs 1–4 with reused buffers and
//!    optional seeded sensor noise, dropout and latency.
//!
//! [`scene`] turns a scenario's obstacles and cameras into the above, at any
//! tick, and [`node`] all robots' cameras at a tick, the step the `formica
//! sense` process (`formica_node::sense`) carries; [`probe`]
//! runs the same step on a JSON case for `formica sense probe`.
//!
//! Key decision: polygons are clipped in `f64` by Sutherland–Hodgman against
//! convex parts (not with parry2d's `f32` polygon intersection); parry2d
//! provides the shapes and distance queries. Everything here is pure: no
//! IPC, no clock; a tick is one call.

pub mod circles;
pub mod detector;
pub mod footprint;
pub mod fov;
pub mod node;
pub mod probe;
pub mod record;
pub mod region;
pub mod scene;

pub use circles::{Circle, GroupedCircle};
pub use detector::{Detection, Detector, DetectorConfig, SensorNoise};
pub use footprint::{Footprint, FootprintError, PreparedFootprint};
pub use fov::{FieldOfView, Pose};
pub use region::VisibleRegion;
