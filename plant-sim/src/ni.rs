//! Negative-imaginary (NI) analysis of a SISO plant under constant positive
//! feedback `u = K·y`, exact where exactness is possible.
//!
//! * **Sign of Im P(jω).** `Im P(jω) = Im(N(jω)·conj D(jω)) / |D(jω)|²`, and the
//!   numerator is `ω·r(ω²)` for a real polynomial `r`. So the sign of
//!   `Im P(jω)` on `ω > 0` is the sign of `r(ω²)`, and its crossings are the
//!   real positive roots of `r` with a sign change: no frequency grid, no
//!   missed narrow band.
//! * **Stable gains.** The roots of `D(s) − K·N(s)` move continuously with
//!   `K`, so stability can change only where one is on the imaginary axis:
//!   at `s = 0` (`K = D(0)/N(0)`), at `s = jω` where `D(jω)/N(jω)` is real
//!   (the same `r` as above: `Im(D·conj N) = −Im(N·conj D)`), and through
//!   infinity when `deg N = deg D`. Between consecutive candidates one
//!   midpoint test settles a whole sub-interval.
//! * **Discrete loops** (ZOH at `dt`) work the same way on the unit circle,
//!   with `Im(Dd(z)·Nd(1/z)) = sin θ · q(cos θ)` on `z = e^{jθ}` (Chebyshev
//!   polynomials of the second kind), and the spectral radius of
//!   `Ad + K·Bd·C/(1 − K·D)` as the midpoint test.
//! * **Step response** of the reference loop `u = K·(y − r)` from the exact
//!   discretisation of the closed loop, with the peak and the 2 % settling
//!   instant refined inside their bracketing step by exact sub-step
//!   propagation.
//!
//! Definitions used (Lanzon & Petersen 2008; Xiong, Petersen & Lanzon 2010):
//! `P` is **SNI** when it has no poles in `Re s ≥ 0` and `Im P(jω) < 0` for
//! all `ω > 0`. `P` is **NI** when it has no poles in `Re s > 0`,
//! `Im P(jω) ≤ 0` for all `ω > 0` that are not poles, every pole `jω₀` with
//! `ω₀ > 0` is simple with residue `lim (s − jω₀)·j·P(s)` real and `≥ 0`, and
//! a pole at the origin is at most double with `lim s²P(s) ≥ 0`.

use nalgebra::{DMatrix, DVector};

use crate::poly::{self, Complex64, Poly, SignPattern};
use crate::ss::{self, DiscreteStateSpace, DiscreteTf, InvalidDt, StateSpace};
use crate::tf::{self, TransferFunction};

/// Log-grid range for the largest `Im P(jω)`, rad/s.
const MAX_IM_RANGE_W: (f64, f64) = (1e-3, 1e4);
/// Grid density for the largest `Im P(jω)`, points per decade.
const MAX_IM_PER_DECADE: usize = 400;
/// Relative distance from the imaginary axis (or the unit circle) below
/// which a root counts as on it.
const AXIS_REL: f64 = 1e-10;
/// A candidate gain is merged across (not a boundary) only when the loop is
/// clearly stable there: every root at least this far inside, relatively.
const CLEARLY_STABLE_REL: f64 = 1e-7;

/// An interval of gains; `None` ends are unbounded.
pub type GainInterval = (Option<f64>, Option<f64>);

/// The polynomial `r` with `Im P(jω) = ω·r(ω²) / |D(jω)|²` (monic `D`).
pub fn im_polynomial(tf: &TransferFunction) -> Poly {
    let (en, on) = even_odd(tf.num());
    let (ed, od) = even_odd(tf.den());
    &(&on * &ed) - &(&en * &od)
}

/// `p(jω) = e(ω²) + j·ω·o(ω²)`: the even and odd parts of `p` as
/// polynomials in `x = ω²`.
fn even_odd(p: &Poly) -> (Poly, Poly) {
    let n = p.degree();
    let mut e = vec![0.0; n / 2 + 1];
    let mut o = vec![0.0; n.div_ceil(2).max(1)];
    for k in 0..=n {
        let a = p.coeff_of_power(k);
        let m = k / 2;
        let signed = if m % 2 == 0 { a } else { -a };
        if k % 2 == 0 {
            e[m] += signed;
        } else {
            o[m] += signed;
        }
    }
    e.reverse();
    o.reverse();
    (Poly::new(e), Poly::new(o))
}

/// The sign of `Im P(jω)` on `ω > 0`, exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct ImSign {
    /// Frequencies (rad/s) where `Im P(jω)` changes sign, ascending.
    pub crossings_w: Vec<f64>,
    /// Frequencies where `Im P(jω)` touches zero without changing sign.
    pub touches_w: Vec<f64>,
    /// Maximal bands `(lo, hi)` of constant sign with that sign (`-1`, `0`,
    /// `1`); `hi = None` is "and above". They cover `(0, ∞)` in order.
    pub bands: Vec<(f64, Option<f64>, i8)>,
}

impl ImSign {
    /// The bands where `Im P(jω) > 0`.
    pub fn positive_bands(&self) -> Vec<(f64, Option<f64>)> {
        self.bands
            .iter()
            .filter(|b| b.2 > 0)
            .map(|b| (b.0, b.1))
            .collect()
    }

    /// `Im P(jω) ≤ 0` for every `ω > 0`.
    pub fn nonpositive(&self) -> bool {
        self.bands.iter().all(|b| b.2 <= 0)
    }

    /// `Im P(jω) < 0` for every `ω > 0`.
    pub fn negative(&self) -> bool {
        self.bands.iter().all(|b| b.2 < 0) && self.touches_w.is_empty()
    }
}

/// The exact sign pattern of `Im P(jω)` on `(0, ∞)`.
pub fn im_sign(tf: &TransferFunction) -> ImSign {
    let r = im_polynomial(tf);
    let pattern = r.positive_sign_pattern();
    let to_w = |x: f64| x.sqrt();
    ImSign {
        crossings_w: pattern.crossings().into_iter().map(to_w).collect(),
        touches_w: pattern.touches(&r).into_iter().map(to_w).collect(),
        bands: bands(&pattern)
            .into_iter()
            .map(|(lo, hi, s)| (to_w(lo), hi.map(to_w), s))
            .collect(),
    }
}

/// Merges a sign pattern into maximal bands of one non-zero sign (a band
/// of sign 0 only when the polynomial vanishes identically).
fn bands(pattern: &SignPattern) -> Vec<(f64, Option<f64>, i8)> {
    let mut out = Vec::new();
    let mut start = 0.0;
    let mut current: Option<(i8, usize)> = None;
    for (i, &s) in pattern.signs.iter().enumerate() {
        if s == 0 {
            continue;
        }
        match current {
            Some((cs, ci)) if cs != s => {
                let at = pattern.points[ci];
                out.push((start, Some(at), cs));
                start = at;
            }
            _ => {}
        }
        current = Some((s, i));
    }
    out.push((start, None, current.map_or(0, |c| c.0)));
    out
}

/// Frequencies (rad/s) where `Im P(jω)` changes sign.
///
/// ```
/// use formica_plant_sim::{models, ni};
/// let w = ni::im_zero_crossings_w(&models::named("ugv-x").unwrap());
/// assert_eq!(w.len(), 3);
/// assert!((w[0] - 3.8957).abs() < 1e-3 && (w[2] - 274.387).abs() < 1e-2);
/// ```
pub fn im_zero_crossings_w(tf: &TransferFunction) -> Vec<f64> {
    im_sign(tf).crossings_w
}

/// Whether the root is on the imaginary axis (relative tolerance).
fn on_axis(p: Complex64) -> bool {
    p.re.abs() <= AXIS_REL * p.norm()
}

/// Strictly negative imaginary: strictly stable and `Im P(jω) < 0` on `ω > 0`.
pub fn is_sni(tf: &TransferFunction) -> bool {
    tf.is_stable() && im_sign(tf).negative()
}

/// Negative imaginary, including the conditions on imaginary-axis poles
/// (see the module documentation).
pub fn is_ni(tf: &TransferFunction) -> bool {
    let poles = tf.poles();
    if poles.iter().any(|&p| p.re > 0.0 && !on_axis(p)) {
        return false;
    }
    if !im_sign(tf).nonpositive() {
        return false;
    }
    let scale = poles.iter().map(|p| p.norm()).fold(1.0, f64::max);
    let at_origin = poles.iter().filter(|p| p.norm() <= 1e-12 * scale).count();
    if at_origin > 2 {
        return false;
    }
    if at_origin == 2 {
        // lim s² P(s) = N(0) / (coefficient of s² in D).
        let r0 = tf.den().coeff_of_power(2);
        if tf.num().constant_term() / r0 < 0.0 {
            return false;
        }
    }
    let dden = tf.den().derivative();
    for &p in poles
        .iter()
        .filter(|p| on_axis(**p) && p.im > 1e-12 * scale)
    {
        let simple = poles
            .iter()
            .filter(|q| (*q - p).norm() <= 1e-6 * p.norm())
            .count()
            == 1;
        if !simple {
            return false;
        }
        let jw = Complex64::new(0.0, p.im);
        let residue = Complex64::new(0.0, 1.0) * tf.num().eval_complex(jw) / dden.eval_complex(jw);
        if residue.im.abs() > 1e-6 * residue.norm() || residue.re < 0.0 {
            return false;
        }
    }
    true
}

/// The largest `Im P(jω)` and where it is.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MaxIm {
    /// `max Im P(jω)`.
    pub value: f64,
    /// The frequency of the maximum, rad/s.
    pub w: f64,
}

/// The largest `Im P(jω)` over `10⁻³ … 10⁴` rad/s: a 400-per-decade log grid,
/// then golden-section refinement around the best grid point. `None` when
/// `P(jω)` is not finite anywhere on the grid.
pub fn max_im(tf: &TransferFunction) -> Option<MaxIm> {
    let (lo, hi) = (MAX_IM_RANGE_W.0.log10(), MAX_IM_RANGE_W.1.log10());
    let n = ((hi - lo) * MAX_IM_PER_DECADE as f64).round() as usize;
    let im_at = |l: f64| {
        let v = tf.eval(Complex64::new(0.0, 10f64.powf(l))).im;
        if v.is_finite() { v } else { f64::NEG_INFINITY }
    };
    let grid = |i: usize| lo + (hi - lo) * i as f64 / n as f64;
    let (best_i, best) = (0..=n)
        .map(|i| (i, im_at(grid(i))))
        .max_by(|a, b| a.1.total_cmp(&b.1))?;
    if !best.is_finite() {
        return None;
    }
    let a = grid(best_i.saturating_sub(1));
    let b = grid((best_i + 1).min(n));
    let (l, v) = golden_max(im_at, a, b, 60);
    Some(if v > best {
        MaxIm {
            value: v,
            w: 10f64.powf(l),
        }
    } else {
        MaxIm {
            value: best,
            w: 10f64.powf(grid(best_i)),
        }
    })
}

/// Golden-section search for the maximum of `f` on `[a, b]`.
fn golden_max(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, iters: usize) -> (f64, f64) {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..iters {
        if fc >= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    if fc >= fd { (c, fc) } else { (d, fd) }
}

/// The DC-gain condition `P(0)·K < 1` of the NI stability lemma.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DcCondition {
    /// `P(0)·K`; `None` when it is infinite (a pole at the origin, `K ≠ 0`).
    pub value: Option<f64>,
    /// `P(0)·K < 1`. With a pole at the origin `P(0)·K` is taken as its limit
    /// along the positive real axis, `±∞`: it holds when that limit is `−∞`.
    pub holds: bool,
    /// Whether the lemma's hypotheses hold, so that `holds` decides
    /// stability: the plant is SNI (a constant gain is NI but never SNI, so
    /// the plant must be the SNI side), `N(∞) = K ≥ 0`, and
    /// `P(∞)·K = 0`. For `K < 0` a true `holds` proves nothing.
    pub lemma_applies: bool,
}

/// The limit of `P(s)` as `s → 0⁺` along the real axis.
fn limit_at_zero(tf: &TransferFunction) -> f64 {
    if tf.num().is_zero() {
        return 0.0;
    }
    // (multiplicity of the root at 0, lowest non-zero coefficient)
    let strip = |p: &Poly| {
        let c = p.coeffs();
        let k = c.iter().rev().take_while(|&&v| v == 0.0).count();
        (k, c[c.len() - 1 - k])
    };
    let (zn, n0) = strip(tf.num());
    let (zd, d0) = strip(tf.den());
    match zn.cmp(&zd) {
        core::cmp::Ordering::Equal => n0 / d0,
        core::cmp::Ordering::Greater => 0.0,
        core::cmp::Ordering::Less => (n0 / d0).signum() * f64::INFINITY,
    }
}

/// The DC-gain condition for gain `k`.
pub fn dc_condition(tf: &TransferFunction, k: f64) -> DcCondition {
    let p0 = limit_at_zero(tf);
    let value = if k == 0.0 { 0.0 } else { p0 * k };
    let strictly = tf.is_strictly_proper() || k == 0.0;
    DcCondition {
        value: value.is_finite().then_some(value),
        holds: value < 1.0,
        lemma_applies: k >= 0.0 && strictly && is_sni(tf),
    }
}

/// `D(s) − K·N(s)` (monic `D`): the closed-loop characteristic polynomial of
/// `u = K·y`.
pub fn closed_loop_polynomial(tf: &TransferFunction, k: f64) -> Poly {
    tf.den() - &tf.num().scale(k)
}

/// Closed-loop poles of `u = K·y`, sorted by real part.
pub fn closed_loop_poles(tf: &TransferFunction, k: f64) -> Vec<Complex64> {
    closed_loop_polynomial(tf, k).roots()
}

/// The loop `u = K·y` is well posed (`1 − K·P(∞) ≠ 0`) and every
/// closed-loop pole is in the open left half-plane.
pub fn closed_loop_stable(tf: &TransferFunction, k: f64) -> bool {
    let p = closed_loop_polynomial(tf, k);
    well_posed(tf, &p) && p.roots().iter().all(|&z| tf::is_open_lhp(z))
}

/// `D − K·N` keeps the plant's order (`1 − K·P(∞) ≠ 0`); for a static
/// plant it must also not vanish identically.
fn well_posed(tf: &TransferFunction, p: &Poly) -> bool {
    p.degree() == tf.order() && !p.is_zero()
}

/// Every closed-loop pole clearly inside the left half-plane (used to merge
/// across a candidate gain that turned out not to be a crossing).
fn closed_loop_clearly_stable(tf: &TransferFunction, k: f64) -> bool {
    let p = closed_loop_polynomial(tf, k);
    well_posed(tf, &p)
        && p.roots()
            .iter()
            .all(|z| z.re < -CLEARLY_STABLE_REL * z.norm())
}

/// The interval of gains `K` containing 0 on which `u = K·y` is stable.
///
/// When `K = 0` is itself marginal (a pole on the axis, e.g. an
/// integrator), the interval is the stable side with 0 as an endpoint (the
/// negative side if both are stable). `None` when there is no such interval;
/// a `None` end is unbounded. Exact up to root-finding accuracy.
///
/// ```
/// use formica_plant_sim::{models, ni};
/// let (lo, hi) = ni::stable_gain_interval(&models::named("ugv-x").unwrap()).unwrap();
/// assert!((lo.unwrap() + 15.1674).abs() < 1e-3);
/// assert!((hi.unwrap() - 0.0271908).abs() < 1e-6);
/// ```
pub fn stable_gain_interval(tf: &TransferFunction) -> Option<GainInterval> {
    let num = tf.num();
    let den = tf.den();
    let mut cands = Vec::new();
    let (n0, d0) = (num.constant_term(), den.constant_term());
    if n0 != 0.0 {
        cands.push(d0 / n0);
    } else if d0 == 0.0 {
        return None; // a closed-loop root fixed at s = 0
    }
    let r = im_polynomial(tf);
    if r.is_zero() {
        // D/N real on the whole axis; only a constant ratio can do that,
        // and then the candidates above and at infinity are all there is.
    } else {
        let poles = tf.poles();
        for x in r.positive_sign_pattern().points {
            let jw = Complex64::new(0.0, x.sqrt());
            let nv = num.eval_complex(jw);
            let dv = den.eval_complex(jw);
            let num_small = nv.norm() <= 1e-12 * num.magnitude_at(x.sqrt());
            match (num_small, near_root(jw, &poles)) {
                (true, true) => return None, // a fixed closed-loop root on the axis
                (true, false) => {}          // K = ∞ there
                _ => cands.push((dv / nv).re),
            }
        }
    }
    if !num.is_zero() && num.degree() == den.degree() {
        cands.push(den.leading() / num.leading());
    }
    interval_around_zero(
        cands,
        |k| closed_loop_stable(tf, k),
        |k| closed_loop_clearly_stable(tf, k),
    )
}

/// Whether `z` is (numerically) one of `roots`: a closed-loop root that no
/// gain moves, if the numerator vanishes there too.
fn near_root(z: Complex64, roots: &[Complex64]) -> bool {
    roots
        .iter()
        .any(|r| (z - r).norm() <= 1e-9 * z.norm().max(1.0))
}

/// Given candidate gains where stability may change, the stable interval
/// containing (or ending at) 0.
///
/// The candidates come from roots of ill-conditioned polynomials when the
/// plant has clustered poles or the sampling is very fast; so the answer is
/// checked at a few more gains inside it, and if any of them is not stable
/// (a candidate was lost) the interval is found by marching and bisection
/// instead. The check never fires for the project's plants; it keeps a lost
/// root from turning into a false certificate.
fn interval_around_zero(
    cands: Vec<f64>,
    stable: impl Fn(f64) -> bool,
    clearly_stable: impl Fn(f64) -> bool,
) -> Option<GainInterval> {
    match exact_interval(cands, &stable, &clearly_stable) {
        Some(iv) if interior_probes(iv).into_iter().all(&stable) => Some(iv),
        Some(_) => marched_interval(&stable),
        None if clearly_stable(0.0) => marched_interval(&stable),
        None => None,
    }
}

fn exact_interval(
    mut cands: Vec<f64>,
    stable: &impl Fn(f64) -> bool,
    clearly_stable: &impl Fn(f64) -> bool,
) -> Option<GainInterval> {
    cands.retain(|c| c.is_finite());
    cands.sort_by(f64::total_cmp);
    cands.dedup_by(|a, b| (*a - *b).abs() <= 1e-13 * a.abs().max(b.abs()));
    let m = cands.len();
    // Sub-interval i is (c[i-1], c[i]) with c[-1] = −∞, c[m] = +∞.
    let probe = |i: usize| -> f64 {
        match (i, m) {
            (_, 0) => 0.0,
            (0, _) => cands[0] - 1.0 - cands[0].abs(),
            (i, m) if i == m => cands[m - 1] + 1.0 + cands[m - 1].abs(),
            (i, _) => 0.5 * (cands[i - 1] + cands[i]),
        }
    };
    let start = match cands.iter().position(|&c| c == 0.0) {
        Some(j) if !clearly_stable(0.0) => {
            // K = 0 is marginal: take the stable side (negative first).
            if stable(probe(j)) {
                j
            } else if stable(probe(j + 1)) {
                j + 1
            } else {
                return None;
            }
        }
        Some(j) => j, // a spurious candidate at 0: merged below
        None => cands.iter().position(|&c| c > 0.0).unwrap_or(m),
    };
    if !stable(probe(start)) {
        return None;
    }
    let (mut lo, mut hi) = (start, start);
    while lo > 0 && clearly_stable(cands[lo - 1]) && stable(probe(lo - 1)) {
        lo -= 1;
    }
    while hi < m && clearly_stable(cands[hi]) && stable(probe(hi + 1)) {
        hi += 1;
    }
    Some(((lo > 0).then(|| cands[lo - 1]), (hi < m).then(|| cands[hi])))
}

/// Gains spread over the inside of an interval, away from its ends.
fn interior_probes((lo, hi): GainInterval) -> Vec<f64> {
    const FRACTIONS: [f64; 5] = [1e-4, 0.1, 0.5, 0.9, 1.0 - 1e-4];
    const REACH: [f64; 5] = [1e-4, 0.1, 1.0, 10.0, 1e3];
    match (lo, hi) {
        (Some(lo), Some(hi)) => FRACTIONS.iter().map(|f| lo + f * (hi - lo)).collect(),
        (None, Some(hi)) => REACH.iter().map(|r| hi - r * hi.abs().max(1.0)).collect(),
        (Some(lo), None) => REACH.iter().map(|r| lo + r * lo.abs().max(1.0)).collect(),
        (None, None) => vec![-1e3, -1.0, 0.0, 1.0, 1e3],
    }
}

/// The stable interval around a stable `K = 0` by a fine geometric march
/// out to `|K| = 1e12` (beyond that: unbounded) and bisection.
fn marched_interval(stable: &impl Fn(f64) -> bool) -> Option<GainInterval> {
    if !stable(0.0) {
        return None;
    }
    let edge = |dir: f64| {
        let mut good = 0.0;
        let mut k = 1e-6 * dir;
        while stable(k) {
            good = k;
            k *= 1.05;
            if k.abs() > 1e12 {
                return None;
            }
        }
        let mut bad = k;
        for _ in 0..100 {
            let mid = 0.5 * (good + bad);
            if stable(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        Some(0.5 * (good + bad))
    };
    Some((edge(-1.0), edge(1.0)))
}

/// The closed-loop matrix `Ad + K·Bd·C/(1 − K·D)` of `u = K·y` around a
/// discrete plant; `None` when the loop is ill-posed (`K·D = 1`).
pub fn discrete_closed_loop_matrix(plant: &DiscreteStateSpace, k: f64) -> Option<DMatrix<f64>> {
    let denom = 1.0 - k * plant.d();
    if denom == 0.0 || !denom.is_finite() {
        return None;
    }
    Some(plant.ad() + plant.bd() * plant.c() * (k / denom))
}

/// Spectral radius of the discrete closed loop; `None` when ill-posed.
pub fn discrete_spectral_radius(plant: &DiscreteStateSpace, k: f64) -> Option<f64> {
    discrete_closed_loop_matrix(plant, k).and_then(|m| poly::spectral_radius(&m))
}

/// Discrete closed-loop stability: spectral radius `< 1` (with a relative
/// margin of `1e-10`, so a pole on the unit circle is not stable).
pub fn discrete_stable(plant: &DiscreteStateSpace, k: f64) -> bool {
    discrete_spectral_radius(plant, k).is_some_and(|r| r < 1.0 - AXIS_REL)
}

/// The interval of gains containing (or ending at) 0 on which the ZOH
/// discretisation at `dt` of `u = K·y` is stable; see
/// [`stable_gain_interval`].
pub fn discrete_stable_gain_interval(
    tf: &TransferFunction,
    dt: f64,
) -> Result<Option<GainInterval>, InvalidDt> {
    let plant = StateSpace::controllable(tf).discretize_zoh(dt)?;
    let dtf = ss::zoh_transfer_function(tf, dt)?;
    Ok(discrete_interval(tf, &plant, &dtf))
}

fn discrete_interval(
    tf: &TransferFunction,
    plant: &DiscreteStateSpace,
    dtf: &DiscreteTf,
) -> Option<GainInterval> {
    let mut cands = Vec::new();
    // z = 1: ZOH keeps the DC gain exactly, Gd(1) = P(0), so the candidate
    // is the continuous one, K = D(0)/N(0), free of interpolation error.
    let (n0, d0) = (tf.num().constant_term(), tf.den().constant_term());
    if n0 != 0.0 {
        cands.push(d0 / n0);
    } else if d0 == 0.0 {
        return None; // a closed-loop root fixed at z = 1
    }
    let mut points: Vec<Complex64> = vec![Complex64::new(-1.0, 0.0)];
    let q = unit_circle_polynomial(&dtf.den, &dtf.num);
    if !q.is_zero() {
        // θ ≈ 0 (z ≈ 1) is the exact candidate above.
        for x in q.near_real_roots_in(-1.0 - 1e-9, 1.0 - 1e-9) {
            let theta = x.clamp(-1.0, 1.0).acos();
            points.push(Complex64::from_polar(1.0, theta));
        }
    }
    for z in points {
        let nv = dtf.num.eval_complex(z);
        let dv = dtf.den_at(z);
        // Horner's error bound for Nd; for Dd the product form is accurate
        // to a few ulps relative, so it is small only next to a pole.
        match (
            nv.norm() <= 1e-12 * dtf.num.magnitude_at(1.0),
            near_root(z, &dtf.poles),
        ) {
            (true, true) => return None,
            (true, false) => {}
            _ => cands.push((dv / nv).re),
        }
    }
    if !dtf.num.is_zero() && dtf.num.degree() == dtf.den.degree() {
        cands.push(dtf.den.leading() / dtf.num.leading());
    }
    if plant.d() != 0.0 {
        cands.push(1.0 / plant.d());
    }
    interval_around_zero(
        cands,
        |k| discrete_stable(plant, k),
        |k| discrete_spectral_radius(plant, k).is_some_and(|r| r < 1.0 - CLEARLY_STABLE_REL),
    )
}

/// `q` with `Im(Dd(e^{jθ})·Nd(e^{−jθ})) = sin θ · q(cos θ)`.
///
/// With `c_m = Σᵢ dᵢ n_{i−m}` (coefficients by power), the imaginary part is
/// `Σ_{m≥1} (c_m − c_{−m}) sin mθ`, and `sin mθ = sin θ · U_{m−1}(cos θ)`.
fn unit_circle_polynomial(den: &Poly, num: &Poly) -> Poly {
    let (dn, nn) = (den.degree() as i64, num.degree() as i64);
    let c = |m: i64| -> f64 {
        (0..=dn)
            .filter(|i| (0..=nn).contains(&(i - m)))
            .map(|i| den.coeff_of_power(i as usize) * num.coeff_of_power((i - m) as usize))
            .sum()
    };
    let top = dn.max(nn);
    let mut q = Poly::zero();
    let mut u_prev = Poly::zero(); // U_{-1}
    let mut u = Poly::constant(1.0); // U_0
    let two_x = Poly::new(vec![2.0, 0.0]);
    for m in 1..=top {
        q = &q + &u.scale(c(m) - c(-m));
        let next = &(&two_x * &u) - &u_prev;
        u_prev = u;
        u = next;
    }
    q
}

/// Steady-state output of the reference loop `u = K·(y − r)` per unit
/// reference, `−K·P(0)/(1 − K·P(0))` (1 for a plant with a pole at the
/// origin); `None` when the loop is not stable, so has no steady state.
pub fn steady_state_fraction(tf: &TransferFunction, k: f64) -> Option<f64> {
    if !closed_loop_stable(tf, k) {
        return None;
    }
    let (n0, d0) = (tf.num().constant_term(), tf.den().constant_term());
    let denom = d0 - k * n0;
    (denom != 0.0).then(|| -k * n0 / denom)
}

/// Step-response figures of `u = K·(y − r)` for a unit step in `r`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StepFigures {
    /// The final value `y(∞)`.
    pub final_value: f64,
    /// Overshoot past the final value, percent of `|y(∞)|` (0 when none).
    pub overshoot_pct: f64,
    /// Time of the overshoot peak, s; `None` when there is no overshoot.
    pub peak_time_s: Option<f64>,
    /// Last time `|y − y(∞)| > 0.02·|y(∞)|`, s; `None` if the simulation
    /// horizon ended first.
    pub settling_2pct_s: Option<f64>,
}

/// The closed loop `u = K·(y − r)` as `ẋ = A x + B r`, `y = C x + D r`.
struct Loop {
    a: DMatrix<f64>,
    b: DVector<f64>,
    c: DVector<f64>,
    d: f64,
}

impl Loop {
    fn new(tf: &TransferFunction, k: f64) -> Option<Self> {
        let plant = StateSpace::controllable(tf);
        let denom = 1.0 - k * plant.d();
        if denom == 0.0 {
            return None;
        }
        let g = k / denom;
        let c = plant.c().transpose();
        Some(Loop {
            a: plant.a() + plant.b() * plant.c() * g,
            b: plant.b() * (-g),
            c: c / denom,
            d: -plant.d() * g,
        })
    }

    fn output(&self, x: &DVector<f64>) -> f64 {
        self.c.dot(x) + self.d
    }

    /// `(e^{A h}, ∫₀^h e^{Aτ} dτ B)` for the unit step input.
    fn propagator(&self, h: f64) -> (DMatrix<f64>, DVector<f64>) {
        ss::zoh_matrices(&self.a, &self.b, h)
    }

    /// The state `h` seconds after `x` (exact, unit input).
    fn advance(&self, x: &DVector<f64>, h: f64) -> DVector<f64> {
        let (phi, gamma) = self.propagator(h);
        phi * x + gamma
    }
}

/// Step-response figures of `u = K·(y − r)`; `None` when the loop is not
/// stable or its final value is 0 (figures relative to it are undefined).
///
/// The closed loop is propagated exactly (ZOH of a constant reference is
/// exact) with a step no longer than `0.05/|λ|` for every mode `λ` that has
/// not yet decayed by `e⁻²⁰`, out to at least `12/min|Re λ|`; the peak and the
/// settling instant are then refined inside their bracketing steps
/// (golden section, bisection) with exact sub-step propagation.
pub fn step_response(tf: &TransferFunction, k: f64) -> Option<StepFigures> {
    let y_ss = steady_state_fraction(tf, k)?;
    if y_ss == 0.0 || !y_ss.is_finite() {
        return None;
    }
    let lp = Loop::new(tf, k)?;
    let poles = closed_loop_poles(tf, k);
    let slowest = poles.iter().map(|p| -p.re).fold(f64::INFINITY, f64::min);
    if slowest.is_nan() || slowest <= 0.0 {
        return None;
    }
    let band = 0.02 * y_ss.abs();
    let dir = y_ss.signum();
    let excursion = |y: f64| dir * (y - y_ss);
    let step_at = |t: f64| {
        let fastest_alive = poles
            .iter()
            .filter(|p| p.re * t > -20.0)
            .map(|p| p.norm())
            .fold(0.0, f64::max);
        let fastest = if fastest_alive > 0.0 {
            fastest_alive
        } else {
            poles.iter().map(|p| p.norm()).fold(0.0, f64::max)
        };
        0.05 / fastest
    };

    const MAX_STEPS: usize = 2_000_000;
    let n = tf.order();
    let mut horizon = 12.0 / slowest;
    let mut t = 0.0;
    let mut x = DVector::zeros(n);
    let mut y = lp.output(&x);
    let mut h = f64::NAN;
    let mut prop = (DMatrix::zeros(n, n), DVector::zeros(n));
    // Peak: best sample, the state one sample before it, and the bracket.
    let mut peak = (excursion(y), t, x.clone(), t, t);
    let mut peak_open = false;
    // Settling: last sample outside the band and the time after it.
    let mut outside: Option<(f64, DVector<f64>, f64)> =
        ((y - y_ss).abs() > band).then(|| (t, x.clone(), f64::NAN));
    let mut steps = 0;
    let mut extensions = 0;
    loop {
        while t < horizon && steps < MAX_STEPS {
            let want = step_at(t);
            if want != h {
                h = want;
                prop = lp.propagator(h);
            }
            let prev = (t, x.clone());
            x = &prop.0 * &x + &prop.1;
            t += h;
            steps += 1;
            y = lp.output(&x);
            if peak_open {
                peak.4 = t;
                peak_open = false;
            }
            if excursion(y) > peak.0 {
                peak = (excursion(y), t, prev.1.clone(), prev.0, t);
                peak_open = true;
            }
            if let Some(o) = outside.as_mut()
                && o.2.is_nan()
            {
                o.2 = t;
            }
            if (y - y_ss).abs() > band {
                outside = Some((t, x.clone(), f64::NAN));
            }
        }
        let still_outside = outside.as_ref().is_some_and(|o| o.2.is_nan());
        if still_outside && extensions < 6 && steps < MAX_STEPS {
            horizon *= 2.0;
            extensions += 1;
        } else {
            break;
        }
    }

    // Refine the peak over [t_{i-1}, t_{i+1}] from the state at t_{i-1}.
    let (mut best, mut peak_t) = (peak.0, peak.1);
    let (x0, t0, t1) = (peak.2, peak.3, peak.4);
    if t1 > t0 {
        let f = |tau: f64| excursion(lp.output(&lp.advance(&x0, tau)));
        let (tau, v) = golden_max(f, 0.0, t1 - t0, 80);
        if v > best {
            best = v;
            peak_t = t0 + tau;
        }
    }
    let overshoot_pct = (100.0 * best / y_ss.abs()).max(0.0);

    // Refine the settling instant inside (t_i, t_{i+1}) by bisection.
    let settling_2pct_s = match outside {
        None => Some(0.0),
        Some((_, _, after)) if after.is_nan() => None,
        Some((ti, xi, after)) => {
            let outside_at = |tau: f64| (lp.output(&lp.advance(&xi, tau)) - y_ss).abs() > band;
            let (mut lo, mut hi) = (0.0, after - ti);
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                if outside_at(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            Some(ti + hi)
        }
    };
    Some(StepFigures {
        final_value: y_ss,
        overshoot_pct,
        peak_time_s: (overshoot_pct > 0.0).then_some(peak_t),
        settling_2pct_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models;
    use proptest::prelude::*;

    /// `x` agrees with a value quoted to some decimals, as a decimal string:
    /// the quoted digits are all correct (half a unit in the last place).
    fn agrees(x: f64, quoted: &str) {
        let want: f64 = quoted.parse().unwrap();
        let decimals = quoted.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
        let half_ulp = 0.5 * 10f64.powi(-decimals) * (1.0 + 1e-9);
        assert!(
            (x - want).abs() <= half_ulp,
            "{x} does not round to {quoted}"
        );
    }

    fn tf(num: &str, den: &str) -> TransferFunction {
        TransferFunction::parse(num, den).unwrap()
    }

    /// CONVENTIONS.md known answers: plant, P(0), crossings, stable interval.
    const KNOWN: [(&str, &str, [&str; 3], [&str; 2]); 4] = [
        (
            "ugv-x",
            "36.7772",
            ["3.8957", "181.063", "274.387"],
            ["-15.1674", "0.0271908"],
        ),
        (
            "ugv-y",
            "38.1819",
            ["5.251", "170.14", "263.51"],
            ["-31.329", "0.026190"],
        ),
        (
            "uav-x",
            "28.5805",
            ["8.568", "62.23", "260.44"],
            ["-122.08", "0.034989"],
        ),
        (
            "uav-y",
            "13.085",
            ["3.333", "161.66", "220.60"],
            ["-19.545", "0.076424"],
        ),
    ];

    #[test]
    fn known_answers_of_the_paper_plants() {
        for (name, p0, crossings, interval) in KNOWN {
            let p = models::named(name).unwrap();
            agrees(p.dc_gain().unwrap(), p0);
            assert!(p.is_stable() && p.is_strictly_proper(), "{name}");
            let w = im_zero_crossings_w(&p);
            assert_eq!(w.len(), 3, "{name}: {w:?}");
            for (got, want) in w.iter().zip(crossings) {
                agrees(*got, want);
            }
            let (lo, hi) = stable_gain_interval(&p).unwrap();
            agrees(lo.unwrap(), interval[0]);
            agrees(hi.unwrap(), interval[1]);
            // The upper end is exactly where the root at s = 0 appears.
            let exact_hi = p.given_den().constant_term() / p.given_num().constant_term();
            assert!((hi.unwrap() - exact_hi).abs() <= 1e-14 * exact_hi, "{name}");
            // None is NI; Im P > 0 between the first two crossings and above the third.
            assert!(!is_ni(&p) && !is_sni(&p), "{name}");
            let bands = im_sign(&p).positive_bands();
            assert_eq!(bands, vec![(w[0], Some(w[1])), (w[2], None)], "{name}");
            // The paper's gains are inside the true intervals.
            for k in [-0.7, -0.0028, -0.0069, -0.28, -0.69] {
                assert!(closed_loop_stable(&p, k), "{name} at {k}");
            }
        }
    }

    #[test]
    fn ugv_x_crossings_and_interval_to_1e_6() {
        let p = models::named("ugv-x").unwrap();
        let w = im_zero_crossings_w(&p);
        for (got, want) in w.iter().zip([3.8957, 181.063, 274.387]) {
            assert!((got - want).abs() <= 1e-4 * want, "{got} vs {want}");
        }
        // Im P really vanishes there.
        for &wc in &w {
            let v = p.eval(Complex64::new(0.0, wc));
            assert!(v.im.abs() <= 1e-10 * v.norm(), "{wc}: {v}");
        }
        let (lo, hi) = stable_gain_interval(&p).unwrap();
        assert!((lo.unwrap() + 15.1674).abs() <= 1e-5 * 15.1674);
        assert!((hi.unwrap() - 0.0271908).abs() <= 1e-5 * 0.0271908);
    }

    /// The first `K` from 0 along `dir` where `stable` fails, by bisection
    /// after a fine geometric march (so a narrow unstable band is not
    /// jumped over); `None` when still stable at `|K| = 1e9`.
    fn boundary_by_bisection(stable: impl Fn(f64) -> bool, dir: f64) -> Option<f64> {
        let mut good = 0.0;
        let mut k = 1e-5 * dir;
        while stable(k) {
            good = k;
            k *= 1.1;
            if k.abs() > 1e9 {
                return None;
            }
        }
        let mut bad = k;
        for _ in 0..200 {
            let mid = 0.5 * (good + bad);
            if stable(mid) {
                good = mid;
            } else {
                bad = mid;
            }
        }
        Some(0.5 * (good + bad))
    }

    fn spectral_abscissa_stable(tf: &TransferFunction, k: f64) -> bool {
        // Independent of the polynomial path: eigenvalues of A + K B C.
        let ss = StateSpace::controllable(tf);
        let g = k / (1.0 - k * ss.d());
        let a = ss.a() + ss.b() * ss.c() * g;
        poly::eigenvalues(a)
            .unwrap()
            .iter()
            .all(|z| z.re < -1e-12 * z.norm().max(1e-300))
    }

    fn close(a: Option<f64>, b: Option<f64>, rel: f64) -> bool {
        // Beyond the bisection's reach counts as unbounded.
        let a = a.filter(|a| a.abs() < 1e9);
        match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-9),
            _ => false,
        }
    }

    #[test]
    fn exact_intervals_agree_with_bisection_for_the_paper_plants() {
        for name in ["ugv-x", "ugv-y", "uav-x", "uav-y"] {
            let p = models::named(name).unwrap();
            let (lo, hi) = stable_gain_interval(&p).unwrap();
            let blo = boundary_by_bisection(|k| spectral_abscissa_stable(&p, k), -1.0);
            let bhi = boundary_by_bisection(|k| spectral_abscissa_stable(&p, k), 1.0);
            assert!(
                close(lo, blo, 1e-7) && close(hi, bhi, 1e-7),
                "{name}: {lo:?} {hi:?} vs {blo:?} {bhi:?}"
            );
            for dt in [0.005, 0.01, 0.02, 0.05] {
                let plant = StateSpace::controllable(&p).discretize_zoh(dt).unwrap();
                let (dlo, dhi) = discrete_stable_gain_interval(&p, dt).unwrap().unwrap();
                let stable = |k: f64| discrete_spectral_radius(&plant, k).unwrap() < 1.0;
                let blo = boundary_by_bisection(stable, -1.0);
                let bhi = boundary_by_bisection(stable, 1.0);
                assert!(
                    close(dlo, blo, 1e-7) && close(dhi, bhi, 1e-7),
                    "{name} dt {dt}: {dlo:?} {dhi:?} vs {blo:?} {bhi:?}"
                );
                // A faster sampler is closer to the continuous loop.
                assert!(
                    dlo.unwrap() > lo.unwrap() && dlo.unwrap() < 0.0,
                    "{name} dt {dt}"
                );
            }
        }
    }

    #[test]
    fn integrating_plants_have_zero_as_an_end() {
        for name in [
            "ugv-x-int",
            "ugv-y-int",
            "uav-x-int",
            "uav-y-int",
            "ugv-yaw",
        ] {
            let p = models::named(name).unwrap();
            let (lo, hi) = stable_gain_interval(&p).unwrap();
            assert_eq!(hi, Some(0.0), "{name}");
            assert!(
                !closed_loop_stable(&p, 0.0) && !closed_loop_stable(&p, 1e-3),
                "{name}"
            );
            let (dlo, dhi) = discrete_stable_gain_interval(&p, 0.01).unwrap().unwrap();
            assert_eq!(dhi, Some(0.0), "{name}");
            if let Some(lo) = lo {
                let blo = boundary_by_bisection(|k| spectral_abscissa_stable(&p, k), -1.0);
                assert!(close(Some(lo), blo, 1e-7), "{name}: {lo} vs {blo:?}");
            }
            let plant = StateSpace::controllable(&p).discretize_zoh(0.01).unwrap();
            let blo =
                boundary_by_bisection(|k| discrete_spectral_radius(&plant, k).unwrap() < 1.0, -1.0);
            assert!(close(dlo, blo, 1e-7), "{name}: {dlo:?} vs {blo:?}");
            assert_eq!(steady_state_fraction(&p, -0.5), Some(1.0), "{name}");
        }
        // The yaw loop 0.1 s² + s − K is stable for every K < 0.
        assert_eq!(
            stable_gain_interval(&models::named("ugv-yaw").unwrap()),
            Some((None, Some(0.0)))
        );
    }

    #[test]
    fn degenerate_and_high_order_plants() {
        // A static gain 1/2: the loop is ill-posed only at K = 2.
        let p = tf("1", "2");
        assert_eq!(stable_gain_interval(&p), Some((None, Some(2.0))));
        assert!(!closed_loop_stable(&p, 2.0) && closed_loop_stable(&p, 3.0));
        assert_eq!(
            discrete_stable_gain_interval(&p, 0.1).unwrap(),
            Some((None, Some(2.0)))
        );
        // 1/(s+1)^4: (s+1)^4 = K leaves the LHP at K = -4 and K = 1.
        let p = tf("1", "1 4 6 4 1");
        let (lo, hi) = stable_gain_interval(&p).unwrap();
        assert!((lo.unwrap() + 4.0).abs() < 1e-9 && (hi.unwrap() - 1.0).abs() < 1e-12);
        let (_, dhi) = discrete_stable_gain_interval(&p, 0.01).unwrap().unwrap();
        assert!((dhi.unwrap() - 1.0).abs() < 1e-12, "{dhi:?}");
        // 1/(s+1)^20: the same, at K = -1/cos(π/20)^20.
        let den = Poly::from_roots(&[Complex64::new(-1.0, 0.0); 20]);
        let p = TransferFunction::from_polys(Poly::constant(1.0), den).unwrap();
        let (lo, hi) = stable_gain_interval(&p).unwrap();
        let want = -(1.0 / (core::f64::consts::PI / 20.0).cos()).powi(20);
        assert!(
            (lo.unwrap() - want).abs() < 1e-6 * want.abs(),
            "{lo:?} vs {want}"
        );
        assert!((hi.unwrap() - 1.0).abs() < 1e-9);
        // A common factor on the axis: a root no gain moves.
        assert_eq!(stable_gain_interval(&tf("1 0", "1 0 0")), None);
        assert_eq!(stable_gain_interval(&tf("1 0 1", "1 1 1 1")), None);
        // P ≡ 0: the open loop, for every K.
        assert_eq!(stable_gain_interval(&tf("0", "1 1")), Some((None, None)));
    }

    #[test]
    fn ni_definitions_on_textbook_cases() {
        // (num, den, NI, SNI)
        let cases = [
            ("1", "1 1", true, true),
            ("1", "1 1 1", true, true),
            ("1", "1 0", true, false),      // 1/s: Im = -1/ω
            ("-1", "1 0", false, false),    // -1/s: Im = +1/ω
            ("1", "1 0 1", true, false),    // 1/(s²+1): residue 1/2 at j
            ("-1", "1 0 1", false, false),  // residue -1/2
            ("1", "1 0 0", true, false),    // 1/s²: lim s²P = 1
            ("-1", "1 0 0", false, false),  // lim s²P = -1
            ("1", "1 0 0 0", false, false), // triple pole at 0
            ("1", "1 -1", false, false),    // unstable
            ("1 0", "1 1", false, false),   // s/(s+1): Im > 0
            ("0", "1 1", true, false),      // P ≡ 0: Im ≡ 0
        ];
        for (n, d, ni, sni) in cases {
            let p = tf(n, d);
            assert_eq!(is_ni(&p), ni, "{n} / {d}: NI");
            assert_eq!(is_sni(&p), sni, "{n} / {d}: SNI");
        }
    }

    #[test]
    fn touching_zero_is_not_sni() {
        // Im P(jω) = ω r(ω²)/|D|² with r(x) = -(x - 4)²: touches 0 at ω = 2.
        // Build N/D with D = (s+1)^3 and N chosen so that r = o_N e_D − e_N o_D:
        // easier: check the sign machinery on the polynomial directly.
        let r = Poly::new(vec![-1.0, 8.0, -16.0]);
        let pattern = r.positive_sign_pattern();
        assert!(pattern.crossings().is_empty());
        assert_eq!(pattern.touches(&r).len(), 1);
    }

    #[test]
    fn max_im_is_the_true_maximum() {
        let p = models::named("ugv-x").unwrap();
        let m = max_im(&p).unwrap();
        assert!((m.value - 0.0035177).abs() < 1e-7, "{m:?}");
        // Dense check around and across the whole range.
        for i in 0..=200_000 {
            let w = 10f64.powf(-3.0 + 7.0 * i as f64 / 200_000.0);
            let v = p.eval(Complex64::new(0.0, w)).im;
            assert!(v <= m.value * (1.0 + 1e-9), "{w}: {v} > {m:?}");
        }
        let lag = max_im(&tf("1", "1 1")).unwrap();
        assert!(
            (lag.w - 1e4).abs() < 1e-6 && (lag.value + 1e-4).abs() < 1e-9,
            "{lag:?}"
        );
    }

    #[test]
    fn dc_condition_rules() {
        let p = models::named("ugv-x").unwrap();
        let c = dc_condition(&p, -0.7);
        assert!((c.value.unwrap() + 0.7 * 54489.05 / 1481.6).abs() < 1e-12);
        assert!(c.holds && !c.lemma_applies);
        let c = dc_condition(&p, 0.03);
        assert!(!c.holds && !c.lemma_applies);
        let lag = tf("1", "1 1");
        let c = dc_condition(&lag, 0.5);
        assert!(c.holds && c.lemma_applies);
        let c = dc_condition(&lag, 2.0);
        assert!(!c.holds && c.lemma_applies);
        assert!(!closed_loop_stable(&lag, 2.0) && closed_loop_stable(&lag, 0.5));
        // Pole at the origin: the limit along the positive real axis.
        let yaw = models::named("ugv-yaw").unwrap();
        let c = dc_condition(&yaw, -0.5);
        assert_eq!(c.value, None);
        assert!(c.holds);
        let c = dc_condition(&yaw, 0.5);
        assert_eq!(c.value, None);
        assert!(!c.holds);
        assert_eq!(dc_condition(&yaw, 0.0).value, Some(0.0));
    }

    #[test]
    fn closed_loop_poles_are_roots_of_d_minus_kn() {
        let p = models::named("uav-x").unwrap();
        for k in [-0.7, -50.0, 0.01] {
            for z in closed_loop_poles(&p, k) {
                let v = p.den().eval_complex(z) - p.num().eval_complex(z) * k;
                let scale =
                    p.den().magnitude_at(z.norm()) + k.abs() * p.num().magnitude_at(z.norm());
                assert!(v.norm() <= 1e-12 * scale, "{k}: {z} gives {v}");
            }
        }
    }

    #[test]
    fn steady_state_fraction_of_the_paper_master() {
        // CONVENTIONS.md: at K = -0.0028 the UGV master stops short by
        // 1/(1 - K P(0)) ≈ 91 % of its reference.
        let p = models::named("ugv-x").unwrap();
        let k = -0.0028;
        let f = steady_state_fraction(&p, k).unwrap();
        let short = 1.0 / (1.0 - k * p.dc_gain().unwrap());
        assert!((f + short - 1.0).abs() < 1e-14);
        assert!((short - 0.9066).abs() < 1e-3, "{short}");
        assert_eq!(steady_state_fraction(&p, 0.1), None);
    }

    #[test]
    fn step_figures_of_a_first_order_loop() {
        // 1/(s+1), K = -1: y/r = 1/(s+2), y = (1 - e^{-2t})/2.
        let s = step_response(&tf("1", "1 1"), -1.0).unwrap();
        assert!((s.final_value - 0.5).abs() < 1e-15);
        assert_eq!(s.overshoot_pct, 0.0);
        assert_eq!(s.peak_time_s, None);
        let want = 50f64.ln() / 2.0;
        assert!(
            (s.settling_2pct_s.unwrap() - want).abs() < 1e-9 * want,
            "{s:?}"
        );
    }

    #[test]
    fn step_figures_of_a_second_order_loop() {
        // ωn²/(s(s + 2ζωn)) with K = -1: the standard second-order step.
        let (wn, zeta) = (3.0f64, 0.2f64);
        let p = tf(&format!("{}", wn * wn), &format!("1 {} 0", 2.0 * zeta * wn));
        let s = step_response(&p, -1.0).unwrap();
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let overshoot = 100.0 * (-zeta * core::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        assert!(
            (s.overshoot_pct - overshoot).abs() < 1e-6 * overshoot,
            "{s:?} vs {overshoot}"
        );
        let tp = core::f64::consts::PI / wd;
        assert!(
            (s.peak_time_s.unwrap() - tp).abs() < 1e-5 * tp,
            "{s:?} vs {tp}"
        );
        // Settling: the last time |e^{-ζωn t} cos(ωd t − φ)/√(1−ζ²)| > 0.02,
        // found here by brute force on a fine grid.
        let phi = (zeta / (1.0 - zeta * zeta).sqrt()).atan();
        let err =
            |t: f64| (-zeta * wn * t).exp() * (wd * t - phi).cos() / (1.0 - zeta * zeta).sqrt();
        let mut last = 0.0;
        let mut t = 0.0;
        while t < 20.0 {
            if err(t).abs() > 0.02 {
                last = t;
            }
            t += 1e-6;
        }
        let ts = s.settling_2pct_s.unwrap();
        assert!((ts - last).abs() < 1e-5, "{ts} vs {last}");
    }

    #[test]
    fn step_figures_of_ugv_x_match_a_fine_simulation() {
        let p = models::named("ugv-x").unwrap();
        let k = -0.7;
        let s = step_response(&p, k).unwrap();
        // Independent: the discrete plant at 1 ms inside the loop u = K (y - r).
        let plant = StateSpace::controllable(&p).discretize_zoh(1e-4).unwrap();
        let (mut x, mut scratch) = (vec![0.0; 4], vec![0.0; 4]);
        let (mut peak, mut last_out) = (f64::NEG_INFINITY, 0.0);
        let band = 0.02 * s.final_value;
        for i in 0..400_000 {
            let t = i as f64 * 1e-4;
            let y = p_output(&plant, &x);
            peak = peak.max(y);
            if (y - s.final_value).abs() > band {
                last_out = t;
            }
            let u = k * (y - 1.0);
            plant.step(&mut x, u, &mut scratch);
        }
        // The sampled loop at 0.1 ms differs from the continuous one by O(dt).
        let overshoot = 100.0 * (peak - s.final_value) / s.final_value;
        assert!(
            (overshoot - s.overshoot_pct).abs() < 1e-2 * s.overshoot_pct,
            "{overshoot} vs {s:?}"
        );
        assert!(
            (last_out - s.settling_2pct_s.unwrap()).abs() < 1e-2,
            "{last_out} vs {s:?}"
        );
    }

    fn p_output(plant: &DiscreteStateSpace, x: &[f64]) -> f64 {
        (0..x.len()).map(|i| plant.c()[i] * x[i]).sum()
    }

    #[test]
    fn unstable_loops_have_no_step_figures() {
        let p = models::named("ugv-x").unwrap();
        assert_eq!(step_response(&p, 0.1), None);
        assert_eq!(step_response(&p, -20.0), None);
    }

    // ---- property tests -------------------------------------------------

    /// A random stable plant: real poles, lightly to well damped pairs,
    /// zeros anywhere (RHP zeros make the loops interesting), any sign.
    fn stable_plant() -> impl Strategy<Value = TransferFunction> {
        let real = prop::collection::vec(-20.0..-0.2f64, 0..3);
        let pairs = prop::collection::vec((-10.0..-0.1f64, 0.2..30.0f64), 0..3);
        let zeros = prop::collection::vec(-20.0..20.0f64, 0..3);
        (real, pairs, zeros, 0.1..10.0f64, any::<bool>()).prop_filter_map(
            "needs a pole and a proper numerator",
            |(real, pairs, zeros, g, neg)| {
                let mut poles: Vec<Complex64> =
                    real.iter().map(|&r| Complex64::new(r, 0.0)).collect();
                for (re, im) in pairs {
                    poles.push(Complex64::new(re, im));
                    poles.push(Complex64::new(re, -im));
                }
                if poles.is_empty() || zeros.len() >= poles.len() {
                    return None;
                }
                let zeros: Vec<Complex64> = zeros.iter().map(|&z| Complex64::new(z, 0.0)).collect();
                let num = Poly::from_roots(&zeros).scale(if neg { -g } else { g });
                TransferFunction::from_polys(num, Poly::from_roots(&poles)).ok()
            },
        )
    }

    fn config() -> ProptestConfig {
        ProptestConfig {
            cases: 64,
            failure_persistence: None,
            ..ProptestConfig::default()
        }
    }

    proptest! {
        #![proptest_config(config())]

        #[test]
        fn exact_interval_agrees_with_bisection(p in stable_plant()) {
            let (lo, hi) = stable_gain_interval(&p).unwrap();
            let blo = boundary_by_bisection(|k| spectral_abscissa_stable(&p, k), -1.0);
            let bhi = boundary_by_bisection(|k| spectral_abscissa_stable(&p, k), 1.0);
            prop_assert!(close(lo, blo, 1e-6), "lo {:?} vs {:?} for {}", lo, blo, p);
            prop_assert!(close(hi, bhi, 1e-6), "hi {:?} vs {:?} for {}", hi, bhi, p);
        }

        #[test]
        fn exact_discrete_interval_agrees_with_bisection(p in stable_plant(), dt in 0.005..0.2f64) {
            let plant = StateSpace::controllable(&p).discretize_zoh(dt).unwrap();
            let (lo, hi) = discrete_stable_gain_interval(&p, dt).unwrap().unwrap();
            let stable = |k: f64| discrete_spectral_radius(&plant, k).unwrap() < 1.0;
            let blo = boundary_by_bisection(stable, -1.0);
            let bhi = boundary_by_bisection(stable, 1.0);
            // Not 1e-6 as in continuous time: the ZOH transfer function's
            // numerator, which the exact interval solves with, loses digits
            // when every pole sits near z = 1 (6th order at dt = 5 ms).
            // Measured against the eigenvalue bisection over 15 000 random
            // cases: up to 6e-4 relative (a random CI case once failed at
            // 3e-5 under the old bound), never 1e-3.
            prop_assert!(close(lo, blo, 1e-3), "lo {:?} vs {:?} for {} at {}", lo, blo, p, dt);
            prop_assert!(close(hi, bhi, 1e-3), "hi {:?} vs {:?} for {} at {}", hi, bhi, p, dt);
        }

        #[test]
        fn a_loop_reported_stable_is_stable(p in stable_plant(), k in -50.0..50.0f64, dt in 0.005..0.1f64) {
            let r = crate::report::loop_report("custom", &p, k, Some(dt));
            let plant = StateSpace::controllable(&p).discretize_zoh(dt).unwrap();
            if r.loop_stable() {
                prop_assert!(r.closed_loop.poles.iter().all(|z| z[0] < 0.0));
                prop_assert!(spectral_abscissa_stable(&p, k));
                let rho = discrete_closed_loop_matrix(&plant, k)
                    .and_then(|m| poly::spectral_radius(&m))
                    .unwrap();
                prop_assert!(rho < 1.0);
            }
            // The interval's claim: every gain strictly inside is stable.
            if let Some([lo, hi]) = r.closed_loop.stable_gain_interval {
                let inside = lo.is_none_or(|lo| k > lo + 1e-6 * lo.abs())
                    && hi.is_none_or(|hi| k < hi - 1e-6 * hi.abs());
                if inside {
                    prop_assert!(r.closed_loop.stable, "K {} inside {:?} {:?}", k, lo, hi);
                }
            }
        }

        #[test]
        fn discrete_step_settles_at_the_continuous_dc_gain(p in stable_plant(), dt in 0.01..0.1f64) {
            let plant = StateSpace::controllable(&p).discretize_zoh(dt).unwrap();
            let slowest = p.poles().iter().map(|z| -z.re).fold(f64::INFINITY, f64::min);
            let steps = (40.0 / slowest / dt).ceil() as usize;
            let (mut x, mut scratch) = (vec![0.0; p.order()], vec![0.0; p.order()]);
            let mut y = 0.0;
            for _ in 0..steps {
                y = plant.step(&mut x, 1.0, &mut scratch);
            }
            let p0 = p.dc_gain().unwrap();
            let scale = p.num().magnitude_at(0.0) / p.den().constant_term().abs();
            prop_assert!((y - p0).abs() <= 1e-6 * scale.max(p0.abs()), "{} vs {}", y, p0);
        }
    }
}
