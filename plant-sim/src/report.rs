//! One loop's certificate, for people and for JSON.
//!
//! [`loop_report`] runs every analysis of [`crate::ni`] on a plant and a
//! constant gain (and a time step, if given) and gathers the answers in a
//! [`LoopReport`], which serialises to the JSON that `formica check --json`
//! prints. [`render_text`] writes the same facts as a short table followed by
//! sentences that say what does not hold and what is true instead: the paper
//! claims its plants are SNI and certifies its loops with the DC-gain lemma;
//! neither survives its own numbers, and formica says so.
//!
//! No field is ever NaN or infinite: an unbounded interval end, an infinite
//! DC gain, or a figure that does not exist is `None` (JSON `null`).

use core::fmt::Write as _;

use serde::Serialize;

use crate::models;
use crate::ni::{self, DcCondition, MaxIm};
use crate::poly::Complex64;
use crate::ss::StateSpace;
use crate::tf::{PolyInS, TransferFunction};

/// The certificate of one loop `u = K·y` around one plant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopReport {
    /// The model name, or `"custom"`.
    pub plant: String,
    /// The model's one-line description (`None` for a custom plant).
    pub description: Option<&'static str>,
    /// Numerator coefficients as given, highest power first.
    pub numerator: Vec<f64>,
    /// Denominator coefficients as given, highest power first.
    pub denominator: Vec<f64>,
    /// The constant gain `K` of `u = K·y`.
    pub gain: f64,
    /// `P(0)`; `None` with a pole at the origin.
    pub dc_gain: Option<f64>,
    /// Plant poles as `[re, im]`.
    pub poles: Vec<[f64; 2]>,
    /// Set when the poles are ill-conditioned: the estimated worst relative
    /// error, in words (high degree, clustered roots). `None`: accurate.
    pub pole_warning: Option<String>,
    /// Plant zeros as `[re, im]`.
    pub zeros: Vec<[f64; 2]>,
    /// Every plant pole in the open left half-plane.
    pub stable: bool,
    /// `P(∞) = 0`.
    pub strictly_proper: bool,
    /// `deg D − deg N`.
    pub relative_degree: usize,
    /// The negative-imaginary properties of the plant.
    pub ni: NiSection,
    /// The DC-gain condition of the NI lemma for this gain.
    pub dc_condition: DcCondition,
    /// The continuous closed loop.
    pub closed_loop: ClosedLoopSection,
    /// The loop discretised by ZOH at `dt`; `None` without a time step.
    pub discrete: Option<DiscreteSection>,
}

/// Negative-imaginary properties of the plant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NiSection {
    /// Strictly negative imaginary.
    pub sni: bool,
    /// Negative imaginary.
    pub ni: bool,
    /// Frequencies (rad/s) where `Im P(jω)` changes sign.
    pub im_zero_crossings_w: Vec<f64>,
    /// Frequencies where `Im P(jω)` touches zero without changing sign.
    pub im_zero_touches_w: Vec<f64>,
    /// Bands `[lo, hi]` (rad/s) where `Im P(jω) > 0`; `hi = null` is "and above".
    pub positive_im_bands_w: Vec<[Option<f64>; 2]>,
    /// The largest `Im P(jω)` over `10⁻³ … 10⁴` rad/s.
    pub max_im: Option<MaxIm>,
}

/// The continuous closed loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClosedLoopSection {
    /// Roots of `D(s) − K·N(s)` as `[re, im]`.
    pub poles: Vec<[f64; 2]>,
    /// Every closed-loop pole in the open left half-plane.
    pub stable: bool,
    /// The gains around 0 for which the loop is stable; `null` ends are
    /// unbounded, the whole field is `null` when no gain near 0 is stable.
    pub stable_gain_interval: Option<[Option<f64>; 2]>,
    /// `y(∞)/r` of the reference loop `u = K·(y − r)`; `null` if unstable.
    pub steady_state_fraction: Option<f64>,
    /// Unit-step figures of the reference loop.
    pub step: StepSection,
}

/// Unit-step figures of `u = K·(y − r)`; all `null` when the loop is
/// unstable or its final value is 0.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepSection {
    /// Overshoot past the final value, percent (0 when none).
    pub overshoot_pct: Option<f64>,
    /// Last time `|y − y(∞)| > 2 %·|y(∞)|`, s.
    pub settling_2pct_s: Option<f64>,
    /// Time of the overshoot peak, s.
    pub peak_time_s: Option<f64>,
}

/// The loop discretised by zero-order hold.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiscreteSection {
    /// The time step, s.
    pub dt: f64,
    /// Always `"zoh"`.
    pub method: &'static str,
    /// Spectral radius of `Ad + K·Bd·C/(1 − K·D)`; `null` when ill-posed.
    pub spectral_radius: Option<f64>,
    /// Spectral radius `< 1`.
    pub stable: bool,
    /// The gains around 0 for which the discrete loop is stable.
    pub stable_gain_interval: Option<[Option<f64>; 2]>,
}

impl LoopReport {
    /// The closed loop is stable, and so is its discretisation if a time
    /// step was given.
    pub fn loop_stable(&self) -> bool {
        self.closed_loop.stable && self.discrete.as_ref().is_none_or(|d| d.stable)
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn pairs(z: &[Complex64]) -> Vec<[f64; 2]> {
    z.iter().map(|z| [z.re, z.im]).collect()
}

fn interval(i: Option<ni::GainInterval>) -> Option<[Option<f64>; 2]> {
    i.map(|(lo, hi)| [lo, hi])
}

/// Analyses the loop `u = gain·y` around `tf`.
///
/// `name` is the model name (or `"custom"`); `gain` must be finite. `dt`,
/// when given, must be finite and `> 0` (the CLI checks); an unusable `dt`
/// leaves the discrete section out.
pub fn loop_report(name: &str, tf: &TransferFunction, gain: f64, dt: Option<f64>) -> LoopReport {
    let sign = ni::im_sign(tf);
    let stable_cl = ni::closed_loop_stable(tf, gain);
    let step = ni::step_response(tf, gain);
    let discrete = dt.and_then(|dt| {
        let plant = StateSpace::controllable(tf).discretize_zoh(dt).ok()?;
        let radius = ni::discrete_spectral_radius(&plant, gain).and_then(finite);
        Some(DiscreteSection {
            dt,
            method: "zoh",
            spectral_radius: radius,
            stable: ni::discrete_stable(&plant, gain),
            stable_gain_interval: interval(ni::discrete_stable_gain_interval(tf, dt).ok()?),
        })
    });
    LoopReport {
        plant: name.to_string(),
        description: models::describe(name),
        numerator: tf.given_num().coeffs().to_vec(),
        denominator: tf.given_den().coeffs().to_vec(),
        gain,
        dc_gain: tf.dc_gain().and_then(finite),
        poles: pairs(&tf.poles()),
        pole_warning: pole_warning(tf.den(), &tf.poles()),
        zeros: pairs(&tf.zeros()),
        stable: tf.is_stable(),
        strictly_proper: tf.is_strictly_proper(),
        relative_degree: tf.relative_degree(),
        ni: NiSection {
            sni: ni::is_sni(tf),
            ni: ni::is_ni(tf),
            positive_im_bands_w: sign
                .positive_bands()
                .into_iter()
                .map(|(lo, hi)| [Some(lo), hi])
                .collect(),
            im_zero_crossings_w: sign.crossings_w,
            im_zero_touches_w: sign.touches_w,
            max_im: ni::max_im(tf).filter(|m| m.value.is_finite()),
        },
        dc_condition: ni::dc_condition(tf, gain),
        closed_loop: ClosedLoopSection {
            poles: pairs(&ni::closed_loop_poles(tf, gain)),
            stable: stable_cl,
            stable_gain_interval: interval(ni::stable_gain_interval(tf)),
            steady_state_fraction: ni::steady_state_fraction(tf, gain).and_then(finite),
            step: StepSection {
                overshoot_pct: step.map(|s| s.overshoot_pct),
                settling_2pct_s: step.and_then(|s| s.settling_2pct_s),
                peak_time_s: step.and_then(|s| s.peak_time_s),
            },
        },
        discrete,
    }
}

/// Worst relative error of the simple poles, to first order: a root `z` of
/// `D` moves by `eps · Σ|d_k||z|^k / |z D'(z)|` under rounding of the
/// coefficients. Repeated poles are refined as such (`Poly::roots`) and
/// left out. A warning past 1e-6: at degree 60 the poles were noise and
/// nothing said so.
pub fn pole_warning(den: &crate::poly::Poly, poles: &[crate::poly::Complex64]) -> Option<String> {
    let d1 = den.derivative();
    let worst = poles
        .iter()
        .filter(|z| poles.iter().filter(|w| *w == *z).count() == 1 && z.norm() > 0.0)
        .map(|&z| {
            let size = den
                .coeffs()
                .iter()
                .fold(0.0, |acc, &c| acc * z.norm() + c.abs());
            f64::EPSILON * size / (z.norm() * d1.eval_complex(z).norm())
        })
        .fold(0.0, f64::max);
    (worst > 1e-6).then(|| {
        format!(
            "poles are ill-conditioned: relative errors up to about {} (degree {}); read them as estimates",
            sig_n(worst.min(1e300), 2),
            den.degree()
        )
    })
}

/// A number to 5 significant digits, without trailing zeros.
pub fn sig(x: f64) -> String {
    sig_n(x, 5)
}

fn sig_n(x: f64, digits: i32) -> String {
    if x == 0.0 {
        return "0".to_string();
    }
    if !x.is_finite() {
        return if x.is_nan() {
            "NaN".to_string()
        } else if x > 0.0 {
            "inf".to_string()
        } else {
            "-inf".to_string()
        };
    }
    let mag = x.abs().log10().floor() as i32;
    if (-4..6).contains(&mag) {
        let decimals = (digits - 1 - mag).max(0) as usize;
        let s = format!("{x:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{:.*e}", (digits - 1) as usize, x);
        match s.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => s,
        }
    }
}

fn fmt_interval(i: &[Option<f64>; 2]) -> String {
    format!(
        "({}, {})",
        i[0].map_or("-∞".to_string(), sig),
        i[1].map_or("∞".to_string(), sig)
    )
}

fn fmt_roots(z: &[[f64; 2]]) -> String {
    if z.is_empty() {
        return "none".to_string();
    }
    z.iter()
        .filter(|p| p[1] >= 0.0)
        .map(|p| {
            if p[1] > 0.0 {
                format!("{} ± {}j", sig(p[0]), sig(p[1]))
            } else {
                sig(p[0])
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn fmt_list(v: &[f64]) -> String {
    v.iter().map(|&x| sig(x)).collect::<Vec<_>>().join(", ")
}

fn yes(b: bool) -> &'static str {
    if b { "yes" } else { "no" }
}

fn contains(i: &[Option<f64>; 2], k: f64) -> bool {
    i[0].is_none_or(|lo| k > lo) && i[1].is_none_or(|hi| k < hi)
}

/// The bands of positive `Im P(jω)` in words:
/// "on (3.8957, 181.06) rad/s and above 274.39 rad/s".
fn bands_in_words(bands: &[[Option<f64>; 2]]) -> String {
    let parts: Vec<String> = bands
        .iter()
        .map(|b| match (b[0], b[1]) {
            (Some(0.0), None) => "at every frequency".to_string(),
            (Some(lo), None) => format!("above {} rad/s", sig(lo)),
            (Some(0.0), Some(hi)) => format!("below {} rad/s", sig(hi)),
            (lo, hi) => format!(
                "on ({}, {}) rad/s",
                lo.map_or("0".to_string(), sig),
                hi.map_or("∞".to_string(), sig)
            ),
        })
        .collect();
    match parts.len() {
        0 => String::new(),
        1 => parts[0].clone(),
        n => format!("{} and {}", parts[..n - 1].join(", "), parts[n - 1]),
    }
}

/// The human-readable certificate of one loop: a short table, then
/// sentences on what does not hold and what is true instead.
pub fn render_text(r: &LoopReport) -> String {
    let mut out = String::new();
    let name = &r.plant;
    let tf_line = format!(
        "({}) / ({})",
        PolyInS(&crate::poly::Poly::new(r.numerator.clone())),
        PolyInS(&crate::poly::Poly::new(r.denominator.clone()))
    );
    let _ = match r.description {
        Some(d) => writeln!(out, "{name}: {d}"),
        None => writeln!(out, "{name}"),
    };
    let row = |out: &mut String, label: &str, value: String| {
        let _ = writeln!(out, "  {label:<24}{value}");
    };
    row(&mut out, "P(s)", tf_line);
    row(
        &mut out,
        "P(0)",
        r.dc_gain
            .map_or("infinite (pole at the origin)".to_string(), sig),
    );
    row(&mut out, "poles", fmt_roots(&r.poles));
    if let Some(w) = &r.pole_warning {
        row(&mut out, "warning", w.clone());
    }
    row(&mut out, "zeros", fmt_roots(&r.zeros));
    row(
        &mut out,
        "plant",
        format!(
            "{}, {}",
            if r.stable { "stable" } else { "not stable" },
            if r.strictly_proper {
                format!("strictly proper (relative degree {})", r.relative_degree)
            } else {
                "biproper".to_string()
            }
        ),
    );
    row(
        &mut out,
        "NI / SNI",
        format!("{} / {}", yes(r.ni.ni), yes(r.ni.sni)),
    );
    row(
        &mut out,
        "Im P(jω) = 0 at ω",
        if r.ni.im_zero_crossings_w.is_empty() {
            "no crossing".to_string()
        } else {
            format!("{} rad/s", fmt_list(&r.ni.im_zero_crossings_w))
        },
    );
    if let Some(m) = r.ni.max_im {
        row(
            &mut out,
            "max Im P(jω)",
            format!("{} at ω = {} rad/s", sig(m.value), sig(m.w)),
        );
    }
    row(&mut out, "gain K", format!("{}", r.gain));
    let dc = &r.dc_condition;
    row(
        &mut out,
        "DC condition",
        format!(
            "{} {}: {}",
            dc_value_text(r),
            if dc.holds { "< 1" } else { "≥ 1" },
            if !dc.lemma_applies {
                "the NI lemma does not apply"
            } else if dc.holds {
                "the NI lemma certifies stability"
            } else {
                "the NI lemma says unstable"
            }
        ),
    );
    row(
        &mut out,
        "closed-loop poles",
        fmt_roots(&r.closed_loop.poles),
    );
    row(
        &mut out,
        "closed loop",
        format!(
            "{}; stable for K in {}",
            if r.closed_loop.stable {
                "stable"
            } else {
                "unstable"
            },
            r.closed_loop
                .stable_gain_interval
                .as_ref()
                .map_or("no interval around 0".to_string(), fmt_interval)
        ),
    );
    if let Some(f) = r.closed_loop.steady_state_fraction {
        row(
            &mut out,
            "steady state",
            format!("{} % of a reference step (u = K·(y − r))", sig(100.0 * f)),
        );
    }
    if let Some(o) = r.closed_loop.step.overshoot_pct {
        let settle = r
            .closed_loop
            .step
            .settling_2pct_s
            .map_or("beyond the horizon".to_string(), |s| {
                format!("{} s", sig(s))
            });
        row(
            &mut out,
            "unit step",
            format!("overshoot {} %, 2 % settling {settle}", sig(o)),
        );
    }
    if let Some(d) = &r.discrete {
        row(
            &mut out,
            &format!("zoh at dt = {} s", d.dt),
            format!(
                "spectral radius {}, {}; stable for K in {}",
                d.spectral_radius.map_or("undefined".to_string(), sig),
                if d.stable { "stable" } else { "unstable" },
                d.stable_gain_interval
                    .as_ref()
                    .map_or("no interval around 0".to_string(), fmt_interval)
            ),
        );
    }
    out.push('\n');
    for s in sentences(r) {
        let _ = writeln!(out, "  - {s}");
    }
    out
}

fn dc_value_text(r: &LoopReport) -> String {
    match r.dc_condition.value {
        Some(v) => format!("K·P(0) = {}", sig(v)),
        None if r.dc_condition.holds => "K·P(0) → −∞ (pole at the origin)".to_string(),
        None => "K·P(0) → +∞ (pole at the origin)".to_string(),
    }
}

/// What does not hold, and the truth instead.
fn sentences(r: &LoopReport) -> Vec<String> {
    let mut out = Vec::new();
    let name = &r.plant;
    let claims_sni = models::info(name).is_some_and(|m| m.paper_claims_sni);
    let claim = if claims_sni {
        " (the paper claims SNI)"
    } else {
        ""
    };
    if !r.stable {
        out.push(unstable_plant_sentence(name, &r.poles));
    }
    if !r.ni.ni {
        let why = if !r.ni.positive_im_bands_w.is_empty() {
            format!("Im P(jω) > 0 {}", bands_in_words(&r.ni.positive_im_bands_w))
        } else if r.poles.iter().any(|p| p[0] > 0.0) {
            "it has poles in the right half-plane".to_string()
        } else {
            "its imaginary-axis poles fail the residue conditions".to_string()
        };
        out.push(format!("{name} is not negative imaginary: {why}{claim}."));
    } else if !r.ni.sni {
        let why = if !r.stable {
            "it has poles on the imaginary axis".to_string()
        } else if !r.ni.im_zero_touches_w.is_empty() {
            format!(
                "Im P(jω) touches 0 at {} rad/s",
                fmt_list(&r.ni.im_zero_touches_w)
            )
        } else {
            "Im P(jω) is 0 on a band".to_string()
        };
        out.push(format!(
            "{name} is negative imaginary but not strictly: {why}{claim}."
        ));
    }
    let k = r.gain;
    let dc = dc_value_text(r);
    let lhs = if r.dc_condition.holds { "< 1" } else { "≥ 1" };
    if r.dc_condition.lemma_applies {
        out.push(if r.dc_condition.holds {
            format!("The DC-gain lemma applies (plant SNI, K ≥ 0): {dc} < 1 certifies stability.")
        } else {
            format!(
                "The DC-gain lemma applies (plant SNI, K ≥ 0): {dc} ≥ 1, so the loop is not stable."
            )
        });
    } else if k < 0.0 {
        out.push(format!(
            "The DC-gain lemma does not apply: it needs N(∞) ≥ 0 but N(∞) = K = {k} < 0, so {dc} {lhs} proves nothing; the closed-loop poles decide."
        ));
    } else if !r.ni.sni {
        out.push(format!(
            "The DC-gain lemma does not apply: {name} is not SNI (and a constant gain is never SNI), so {dc} {lhs} proves nothing; the closed-loop poles decide."
        ));
    } else {
        out.push(format!(
            "The DC-gain lemma does not apply: P(∞)·K != 0, so {dc} {lhs} proves nothing; the closed-loop poles decide."
        ));
    }
    out.push(stability_sentence(
        &format!("K = {k}"),
        r.closed_loop.stable,
        r.closed_loop.stable_gain_interval.as_ref(),
        k,
        None,
    ));
    if let Some(d) = &r.discrete {
        let radius = d.spectral_radius.map_or(
            "undefined (ill-posed loop, or not computable)".to_string(),
            sig,
        );
        out.push(stability_sentence(
            &format!("At dt = {} s (zoh), K = {k}", d.dt),
            d.stable,
            d.stable_gain_interval.as_ref(),
            k,
            Some(radius),
        ));
    }
    out
}

/// Why the plant is not (asymptotically) stable, in words.
fn unstable_plant_sentence(name: &str, poles: &[[f64; 2]]) -> String {
    let on_axis = |p: &[f64; 2]| p[0].abs() <= 1e-10 * p[0].hypot(p[1]);
    let rhp: Vec<[f64; 2]> = poles
        .iter()
        .copied()
        .filter(|p| p[0] > 0.0 && !on_axis(p))
        .collect();
    if !rhp.is_empty() {
        return format!(
            "{name} is unstable: it has poles in the right half-plane at {}.",
            fmt_roots(&rhp)
        );
    }
    let origin = poles.iter().filter(|p| p[0] == 0.0 && p[1] == 0.0).count();
    let axis: Vec<[f64; 2]> = poles
        .iter()
        .copied()
        .filter(|p| on_axis(p) && p[1] != 0.0)
        .collect();
    let mut parts = Vec::new();
    match origin {
        0 => {}
        1 => parts.push("a pole at the origin (it integrates)".to_string()),
        n => parts.push(format!("{n} poles at the origin")),
    }
    if !axis.is_empty() {
        parts.push(format!(
            "poles on the imaginary axis at {}",
            fmt_roots(&axis)
        ));
    }
    format!(
        "{name} is not asymptotically stable: it has {}; a loop around it can still be.",
        parts.join(" and ")
    )
}

fn stability_sentence(
    subject: &str,
    stable: bool,
    interval: Option<&[Option<f64>; 2]>,
    k: f64,
    radius: Option<String>,
) -> String {
    let radius = radius.map_or(String::new(), |r| format!(" (spectral radius {r})"));
    match (stable, interval) {
        (true, Some(i)) if contains(i, k) => {
            format!(
                "{subject} is stable{radius}: it lies inside {}.",
                fmt_interval(i)
            )
        }
        (true, Some(i)) => format!(
            "{subject} is stable{radius}, in a separate stable range outside {} around 0.",
            fmt_interval(i)
        ),
        (true, None) => format!("{subject} is stable{radius}, although K = 0 is not."),
        (false, Some(i)) => format!(
            "{subject} is not stable{radius}: the stable gains around 0 are {}.",
            fmt_interval(i)
        ),
        (false, None) => format!("{subject} is not stable{radius}, and no gain near 0 is."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_short_and_exact_enough() {
        assert_eq!(sig(3.8957135612944884), "3.8957");
        assert_eq!(sig(181.06328186357152), "181.06");
        assert_eq!(sig(-15.167376939122288), "-15.167");
        assert_eq!(sig(0.027190784203431694), "0.027191");
        assert_eq!(sig(-0.7), "-0.7");
        assert_eq!(sig(1234567.0), "1.2346e6");
        assert_eq!(sig(0.0), "0");
    }

    #[test]
    fn ugv_x_report_tells_the_truth() {
        let tf = models::named("ugv-x").unwrap();
        let r = loop_report("ugv-x", &tf, -0.7, Some(0.01));
        assert!(r.loop_stable());
        assert!(!r.ni.sni && !r.ni.ni);
        assert!(!r.dc_condition.lemma_applies && r.dc_condition.holds);
        let text = render_text(&r);
        assert!(
            text.contains("ugv-x is not negative imaginary: Im P(jω) > 0 on (3.8957, 181.06) rad/s and above 274.39 rad/s (the paper claims SNI)."),
            "{text}"
        );
        assert!(
            text.contains("K = -0.7 is stable: it lies inside (-15.167, 0.027191)."),
            "{text}"
        );
        assert!(text.contains("N(∞) = K = -0.7 < 0"), "{text}");
    }

    #[test]
    fn unstable_gain_is_reported_with_the_interval() {
        let tf = models::named("ugv-x").unwrap();
        let r = loop_report("ugv-x", &tf, 0.1, None);
        assert!(!r.loop_stable());
        assert_eq!(r.closed_loop.steady_state_fraction, None);
        assert_eq!(r.closed_loop.step.overshoot_pct, None);
        let text = render_text(&r);
        assert!(
            text.contains(
                "K = 0.1 is not stable: the stable gains around 0 are (-15.167, 0.027191)."
            ),
            "{text}"
        );
    }

    #[test]
    fn integrator_reports_the_limit_rule_and_a_half_open_interval() {
        let tf = models::named("ugv-yaw").unwrap();
        let r = loop_report("ugv-yaw", &tf, -0.5, Some(0.01));
        assert_eq!(r.dc_gain, None);
        assert_eq!(r.dc_condition.value, None);
        assert!(r.dc_condition.holds);
        assert_eq!(r.closed_loop.stable_gain_interval, Some([None, Some(0.0)]));
        assert_eq!(r.closed_loop.steady_state_fraction, Some(1.0));
        assert!(r.ni.ni && !r.ni.sni);
        let text = render_text(&r);
        assert!(
            text.contains(
                "negative imaginary but not strictly: it has poles on the imaginary axis."
            ),
            "{text}"
        );
        assert!(
            text.contains("a pole at the origin (it integrates)"),
            "{text}"
        );
    }

    #[test]
    fn positive_bands_in_words() {
        assert_eq!(
            bands_in_words(&[
                [Some(1.0), Some(2.0)],
                [Some(3.0), Some(4.0)],
                [Some(5.0), None]
            ]),
            "on (1, 2) rad/s, on (3, 4) rad/s and above 5 rad/s"
        );
        assert_eq!(bands_in_words(&[[Some(0.0), None]]), "at every frequency");
        assert_eq!(bands_in_words(&[[Some(0.0), Some(2.0)]]), "below 2 rad/s");
    }

    #[test]
    fn ill_conditioned_poles_are_flagged() {
        use crate::poly::{Complex64, Poly};
        let tf = crate::models::named("ugv-x").unwrap();
        assert_eq!(pole_warning(tf.den(), &tf.poles()), None);
        // Wilkinson: roots -1 … -25 are famously sensitive.
        let roots: Vec<Complex64> = (1..=25).map(|k| Complex64::new(-(k as f64), 0.0)).collect();
        let p = Poly::from_roots(&roots);
        let w = pole_warning(&p, &p.roots()).expect("flagged");
        assert!(w.contains("degree 25"), "{w}");
    }
}
