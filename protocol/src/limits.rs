//! Upper bounds on every number a user gives, in one place so the key
//! reference and the README can quote them.
//!
//! Each bound names the failure it prevents: a time that becomes a
//! `Duration` (or is added to an `Instant`) panics when it is huge; work
//! proportional to a count (ticks, vertices, faults) hangs a run before it
//! starts; a coordinate near `f64::MAX` overflows the first distance
//! computed from it and turns geometry into NaN without an error. Values
//! past a bound are bad input (exit 2, naming the field), never clamped.

/// Every time a user gives — simulated (`duration_s`, chaos `at` and `for`)
/// or wall clock (`timing.deadline_ms`, `supervision.hang_timeout_ms`,
/// `window_s`, backoffs) — is at most one day.
pub const MAX_TIME_S: f64 = 86_400.0;

/// The same bound for the keys given in milliseconds.
pub const MAX_TIME_MS: f64 = MAX_TIME_S * 1e3;

/// Most ticks a run may have (`duration_s / dt_s`): 10 million, 28 h at
/// 100 Hz. The plant records every tick; this keeps a run's journal in GB,
/// not TB.
pub const MAX_TICKS: f64 = 1e7;

/// Shortest tick on the realtime clock: below a millisecond the wall clock
/// cannot be kept (every tick misses its deadline and the journal fills
/// with misses) on the machines formica targets.
pub const MIN_REALTIME_DT_S: f64 = 1e-3;

/// Every coordinate and length (positions, offsets, waypoints, obstacle
/// vertices, sizes, ranges) lies within ±1000 km. Squared distances of such
/// values stay far from overflow and keep micrometre resolution.
pub const MAX_COORD_M: f64 = 1e6;

/// Most vertices of one obstacle polygon: the detector clips every polygon
/// against every camera each tick.
pub const MAX_POLYGON_VERTICES: usize = 1024;

/// Largest scenario file read (a 1024-robot swarm written out is ~200 kB).
pub const MAX_SCENARIO_BYTES: u64 = 16 << 20;

/// Largest σ of a `noise` sensor fault: beyond it a reading is no reading,
/// and σ near `f64::MAX` overflows the controller to NaN.
pub const MAX_NOISE_M: f64 = 100.0;

/// Longest `delay` sensor fault: the agent keeps every reading of that span.
pub const MAX_DELAY_S: f64 = 60.0;

/// Highest rate of a `random` fault process.
pub const MAX_FAULT_RATE_PER_S: f64 = 1000.0;

/// Most faults one `random` process expands to (its `count`, or the draws of
/// its rate over the run).
pub const MAX_RANDOM_FAULTS: usize = 100_000;

/// A number as an error message shows it: `1e300`, not 301 digits.
pub fn show(x: f64) -> String {
    if x != 0.0 && !(1e-4..1e9).contains(&x.abs()) {
        format!("{x:e}")
    } else {
        format!("{x}")
    }
}

/// Coefficients of an inline transfer function's numerator or denominator:
/// order 11 at most, far above any vehicle model and small enough that the
/// certificate's polynomial roots stay exact.
pub const MAX_TF_COEFFS: usize = 12;
/// Largest magnitude of one transfer-function coefficient.
pub const MAX_TF_COEFF: f64 = 1e12;

/// Why an inline transfer function's coefficients are unusable, if they
/// are. (Whether it is proper and realisable is the plant library's call.)
pub fn transfer_function_ok(num: &[f64], den: &[f64]) -> Result<(), String> {
    for (part, c) in [("num", num), ("den", den)] {
        if c.is_empty() || c.len() > MAX_TF_COEFFS {
            return Err(format!(
                "{part} must have 1 to {MAX_TF_COEFFS} coefficients (descending powers of s), got {}",
                c.len()
            ));
        }
        if !c.iter().all(|v| v.is_finite() && v.abs() <= MAX_TF_COEFF) {
            return Err(format!(
                "{part}: every coefficient must be finite and within ±{MAX_TF_COEFF:e}"
            ));
        }
    }
    if den.iter().all(|&v| v == 0.0) {
        return Err("den must not be all zeros".into());
    }
    Ok(())
}

/// Largest yaw rate any agent commands and any vehicle executes (rad/s):
/// agents saturate to it, the plant clamps to it.
pub const MAX_YAW_RATE_RADPS: f64 = 2.0;

/// An angle wrapped to (−π, π]: relative yaws on the wire and in every law.
pub fn wrap_angle(a: f64) -> f64 {
    let t = core::f64::consts::TAU;
    let w = a - t * (a / t).round();
    if w <= -core::f64::consts::PI {
        w + t
    } else {
        w
    }
}

/// Whether every value is finite and within ±[`MAX_COORD_M`].
pub fn coordinates_ok(values: &[f64]) -> bool {
    values
        .iter()
        .all(|v| v.is_finite() && v.abs() <= MAX_COORD_M)
}

/// Why `dt_s`, `duration_s` and the clock cannot make a run, if they
/// cannot: the field to blame and what is wrong. `duration_field` names
/// where the duration came from (`duration_s` or `--duration`).
pub fn run_length(
    dt_s: f64,
    duration_s: f64,
    realtime: bool,
    duration_field: &'static str,
) -> Result<(), (&'static str, String)> {
    if realtime && dt_s < MIN_REALTIME_DT_S {
        return Err((
            "dt_s",
            format!(
                "{} s is too short for the realtime clock: at least {MIN_REALTIME_DT_S} s (1 ms)",
                show(dt_s)
            ),
        ));
    }
    if duration_s > MAX_TIME_S {
        return Err((
            duration_field,
            format!("{} s: at most {MAX_TIME_S} s (one day)", show(duration_s)),
        ));
    }
    if duration_s < dt_s {
        return Err((
            duration_field,
            format!(
                "{} s is shorter than one tick (dt_s = {} s): nothing would fly",
                show(duration_s),
                show(dt_s)
            ),
        ));
    }
    if duration_s / dt_s > MAX_TICKS {
        return Err((
            duration_field,
            format!(
                "{} ticks of {} s: at most {MAX_TICKS:e} (lengthen dt_s or shorten the run)",
                show((duration_s / dt_s).round()),
                show(dt_s)
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_length_names_what_is_wrong() {
        assert!(run_length(0.01, 60.0, false, "duration_s").is_ok());
        assert!(run_length(0.001, 60.0, true, "duration_s").is_ok());
        let err = |dt, d, rt| run_length(dt, d, rt, "--duration").unwrap_err();
        assert_eq!(err(1e-6, 2.0, true).0, "dt_s");
        assert_eq!(err(0.01, 1e300, false).0, "--duration");
        assert!(err(0.01, 1e300, false).1.contains("one day"));
        assert!(err(0.1, 0.05, false).1.contains("shorter than one tick"));
        assert!(err(1e-6, 100.0, false).1.contains("ticks"));
    }

    #[test]
    fn huge_numbers_are_shown_short() {
        assert_eq!(show(1e300), "1e300");
        assert_eq!(show(0.01), "0.01");
        assert_eq!(show(86400.0), "86400");
    }

    #[test]
    fn coordinates_are_bounded() {
        assert!(coordinates_ok(&[0.0, -MAX_COORD_M, MAX_COORD_M]));
        assert!(!coordinates_ok(&[1e308]));
        assert!(!coordinates_ok(&[f64::NAN]));
        assert!(!coordinates_ok(&[-f64::INFINITY]));
    }
}
