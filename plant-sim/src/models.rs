//! Named plant models: the paper's identified vehicles (Tables I and II),
//! their position-holding variants, and formica's yaw model.
//!
//! The paper's models are type 0: commanded to zero velocity a robot drifts
//! back to where its model state is zero. The `-int` variants move the
//! slowest real pole to the origin and rescale so that `lim_{s→0} s·P(s) = 1`:
//! the robot holds position at zero command and moves at the commanded speed
//! in steady state. They are computed from the base model's poles here, not
//! typed in, so they stay consistent with the tables.

use crate::poly::Poly;
use crate::tf::TransferFunction;

/// What is known about one named model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelInfo {
    /// The name accepted by [`named`].
    pub name: &'static str,
    /// One line for people.
    pub description: &'static str,
    /// Whether the paper claims this plant is strictly negative imaginary.
    pub paper_claims_sni: bool,
    /// The constant NI gains the paper uses for this vehicle and axis
    /// (master/reference then consensus), as printed; empty when none.
    pub paper_gains: &'static [f64],
}

/// Every model name, in a stable order.
pub const MODEL_NAMES: [&str; 9] = [
    "ugv-x",
    "ugv-y",
    "uav-x",
    "uav-y",
    "ugv-x-int",
    "ugv-y-int",
    "uav-x-int",
    "uav-y-int",
    "ugv-yaw",
];

/// UGV gains as printed in the paper's Test 1 (reference, consensus). They
/// look 100× too small (a cm/m mix-up); formica reports them as printed.
const UGV_GAINS: &[f64] = &[-0.0028, -0.0069];
/// UAV gain as printed (Test 1 and the section VI stability argument).
const UAV_GAINS: &[f64] = &[-0.7];
/// UGV yaw-consensus gains as printed in Test 1.
const YAW_GAINS: &[f64] = &[-0.0056, -0.0107];

/// Information on every model, in [`MODEL_NAMES`] order.
pub const MODELS: [ModelInfo; 9] = [
    ModelInfo {
        name: "ugv-x",
        description: "UGV x velocity set point -> x position (paper Table I)",
        paper_claims_sni: true,
        paper_gains: UGV_GAINS,
    },
    ModelInfo {
        name: "ugv-y",
        description: "UGV y velocity set point -> y position (paper Table I)",
        paper_claims_sni: true,
        paper_gains: UGV_GAINS,
    },
    ModelInfo {
        name: "uav-x",
        description: "UAV x velocity set point -> x position (paper Table II)",
        paper_claims_sni: true,
        paper_gains: UAV_GAINS,
    },
    ModelInfo {
        name: "uav-y",
        description: "UAV y velocity set point -> y position (paper Table II; -0.05 s^3 + -0.52 s^2 read as -0.52)",
        paper_claims_sni: true,
        paper_gains: UAV_GAINS,
    },
    ModelInfo {
        name: "ugv-x-int",
        description: "ugv-x with its slowest pole moved to the origin, velocity gain 1 (holds position)",
        paper_claims_sni: false,
        paper_gains: UGV_GAINS,
    },
    ModelInfo {
        name: "ugv-y-int",
        description: "ugv-y with its slowest pole moved to the origin, velocity gain 1 (holds position)",
        paper_claims_sni: false,
        paper_gains: UGV_GAINS,
    },
    ModelInfo {
        name: "uav-x-int",
        description: "uav-x with its slowest pole moved to the origin, velocity gain 1 (holds position)",
        paper_claims_sni: false,
        paper_gains: UAV_GAINS,
    },
    ModelInfo {
        name: "uav-y-int",
        description: "uav-y with its slowest pole moved to the origin, velocity gain 1 (holds position)",
        paper_claims_sni: false,
        paper_gains: UAV_GAINS,
    },
    ModelInfo {
        name: "ugv-yaw",
        description: "UGV yaw-rate set point (rad/s) -> yaw (rad), 1/(s(0.1 s + 1)); formica's assumption",
        paper_claims_sni: false,
        paper_gains: YAW_GAINS,
    },
];

/// A model name that does not exist.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown model '{name}' (valid: {})", MODEL_NAMES.join(", "))]
pub struct UnknownModel {
    /// The name asked for.
    pub name: String,
}

/// Numerator and denominator of the paper's four plants, highest power
/// first (CONVENTIONS.md, Tables I and II).
const UGV_X: (&[f64], &[f64]) = (
    &[-0.043, 5.16, -1860.11, 54489.05],
    &[1.0, 86.155, 54490.53, 29510.63, 1481.6],
);
const UGV_Y: (&[f64], &[f64]) = (
    &[-0.043, 4.24, -1494.74, 48347.83],
    &[1.0, 88.9, 54883.91, 49242.03, 1266.25],
);
const UAV_X: (&[f64], &[f64]) = (
    &[-0.0426, 6.76, -153.90, 33206.86],
    &[1.0, 86.15, 54490.53, 24730.20, 1161.87],
);
const UAV_Y: (&[f64], &[f64]) = (
    &[-0.05, -0.52, -1144.04, 29990.15],
    &[1.0, 101.06, 52978.06, 23472.45, 2291.96],
);

/// The UGV yaw model's time constant in seconds.
///
/// The paper gives no yaw model. formica assumes the yaw-rate loop is a
/// first-order lag, so yaw-rate set point → yaw angle is
/// `P(s) = G / (s (τ s + 1))` with `τ = 0.1 s` and `G = 1` (rad/s → rad):
/// the paper's yaw gains only give a plausible response in radians.
pub const YAW_TAU_S: f64 = 0.1;
/// The UGV yaw model's gain (rad/s → rad); see [`YAW_TAU_S`].
pub const YAW_GAIN: f64 = 1.0;

/// Information on a named model.
pub fn info(name: &str) -> Option<&'static ModelInfo> {
    MODELS.iter().find(|m| m.name == name)
}

/// One-line description of a named model.
pub fn describe(name: &str) -> Option<&'static str> {
    info(name).map(|m| m.description)
}

/// The named model's transfer function.
///
/// ```
/// use formica_plant_sim::models;
/// let p = models::named("uav-x").unwrap();
/// assert!((p.dc_gain().unwrap() - 33206.86 / 1161.87).abs() < 1e-12);
/// assert!(models::named("uav-z").unwrap_err().to_string().contains("ugv-yaw"));
/// ```
pub fn named(name: &str) -> Result<TransferFunction, UnknownModel> {
    let base = |(n, d): (&[f64], &[f64])| {
        TransferFunction::new(n, d).expect("the paper's tables are valid transfer functions")
    };
    let integrating =
        |nd| with_integrator(&base(nd)).expect("the paper's plants have real poles and P(0) != 0");
    Ok(match name {
        "ugv-x" => base(UGV_X),
        "ugv-y" => base(UGV_Y),
        "uav-x" => base(UAV_X),
        "uav-y" => base(UAV_Y),
        "ugv-x-int" => integrating(UGV_X),
        "ugv-y-int" => integrating(UGV_Y),
        "uav-x-int" => integrating(UAV_X),
        "uav-y-int" => integrating(UAV_Y),
        "ugv-yaw" => TransferFunction::new(&[YAW_GAIN], &[YAW_TAU_S, 1.0, 0.0])
            .expect("the yaw model is a valid transfer function"),
        _ => {
            return Err(UnknownModel {
                name: name.to_string(),
            });
        }
    })
}

/// Why a scenario's model cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Unknown(#[from] UnknownModel),
    #[error("inline transfer function: {0}")]
    Tf(#[from] crate::tf::TfError),
}

/// The transfer function of a scenario's model: a named one from the
/// library, or the user's own written inline.
pub fn resolve(model: &protocol::scenario::Model) -> Result<TransferFunction, ModelError> {
    use protocol::scenario::Model;
    Ok(match model {
        Model::Named(name) => named(name)?,
        Model::Tf { num, den } => TransferFunction::new(num, den)?,
    })
}

/// `P` with its slowest real pole `p` moved to the origin and rescaled to
/// unit velocity gain: with `D(s) = (s − p) R(s)`,
/// `P_int(s) = g N(s) / (s R(s))`, `g = R(0) / N(0)`, so
/// `lim_{s→0} s·P_int(s) = 1`. `None` when `P` has no real pole, already has
/// a pole at the origin, or `N(0) = 0`.
pub fn with_integrator(tf: &TransferFunction) -> Option<TransferFunction> {
    let slowest = tf
        .poles()
        .into_iter()
        .filter(|p| p.im == 0.0)
        .min_by(|a, b| a.re.abs().total_cmp(&b.re.abs()))?;
    if slowest.re == 0.0 {
        return None;
    }
    // Forward deflation removes the smallest root stably.
    let (rest, _remainder) = tf.den().deflate(slowest.re);
    let n0 = tf.num().constant_term();
    if n0 == 0.0 {
        return None;
    }
    let g = rest.constant_term() / n0;
    let den = &rest * &Poly::x();
    TransferFunction::from_polys(tf.num().scale(g), den).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::poly::Complex64;

    #[test]
    fn every_name_builds_and_is_described() {
        for name in MODEL_NAMES {
            assert!(named(name).is_ok(), "{name}");
            assert!(describe(name).is_some(), "{name}");
        }
        assert_eq!(MODELS.map(|m| m.name), MODEL_NAMES);
        let err = named("ugv-z").unwrap_err().to_string();
        assert!(
            err.contains("'ugv-z'") && err.contains("uav-y-int"),
            "{err}"
        );
    }

    #[test]
    fn paper_tables_are_verbatim() {
        let p = named("uav-y").unwrap();
        assert_eq!(p.given_num().coeffs(), &[-0.05, -0.52, -1144.04, 29990.15]);
        assert_eq!(
            p.given_den().coeffs(),
            &[1.0, 101.06, 52978.06, 23472.45, 2291.96]
        );
    }

    #[test]
    fn integrating_variants_hold_position_at_unit_velocity_gain() {
        for base in ["ugv-x", "ugv-y", "uav-x", "uav-y"] {
            let p = named(base).unwrap();
            let q = named(&format!("{base}-int")).unwrap();
            let poles = q.poles();
            assert_eq!(
                poles
                    .iter()
                    .filter(|z| **z == Complex64::new(0.0, 0.0))
                    .count(),
                1
            );
            assert_eq!(q.dc_gain(), None);
            // lim s P(s) = N(0) / (D(s)/s at 0).
            let (r, rem) = q.den().deflate(0.0);
            assert_eq!(rem, 0.0);
            let velocity_gain = q.num().constant_term() / r.constant_term();
            assert!(
                (velocity_gain - 1.0).abs() < 1e-12,
                "{base}: {velocity_gain}"
            );
            // The other poles are the base model's.
            let base_poles = p.poles();
            let slowest = base_poles
                .iter()
                .filter(|z| z.im == 0.0)
                .min_by(|a, b| a.re.abs().total_cmp(&b.re.abs()))
                .unwrap();
            for z in base_poles.iter().filter(|z| *z != slowest) {
                assert!(
                    poles.iter().any(|w| (w - z).norm() < 1e-9 * z.norm()),
                    "{base}: {z}"
                );
            }
            // Same shape at high frequency up to the gain factor.
            let s = Complex64::new(0.0, 1e3);
            let ratio = q.eval(s) / p.eval(s);
            assert!((ratio.im / ratio.re).abs() < 1e-2, "{base}: {ratio}");
        }
    }

    #[test]
    fn yaw_model_is_an_integrator_with_a_lag() {
        let p = named("ugv-yaw").unwrap();
        let poles = p.poles();
        assert_eq!(
            poles,
            vec![Complex64::new(-10.0, 0.0), Complex64::new(0.0, 0.0)]
        );
        assert_eq!(p.num().coeffs(), &[10.0]);
    }
}
