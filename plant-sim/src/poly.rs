//! Real polynomials, coefficients highest power first.
//!
//! Everything the NI analysis needs reduces to roots of small real
//! polynomials (degree ≤ ~10). Roots come from the eigenvalues of a balanced
//! companion matrix (nalgebra's real Schur form), then each is polished by
//! Newton's method on the *original* coefficients, so the answer is limited
//! by the polynomial's own conditioning, not by the eigen-solver's.
//! Exact zeros of the constant term are split off first: an integrator's pole
//! is reported as exactly `0`, not `±1e-17`, so "on the imaginary axis" is a
//! fact, not a tolerance.

use core::ops::{Add, Mul, Neg, Sub};

use nalgebra::DMatrix;

/// A complex number in double precision (nalgebra's re-export of num-complex).
pub type Complex64 = nalgebra::Complex<f64>;

/// Relative size of `|im|` below which a root is taken as real.
const REAL_CLEAN_REL: f64 = 1e-12;
/// Relative size of `|im|` below which a root is a *candidate* real root of a
/// sign pattern (a double root comes out of the eigen-solver split by about
/// `sqrt(eps)`); candidates are then confirmed by a sign change.
const NEAR_REAL_REL: f64 = 1e-6;
/// Relative distance within which root estimates are candidates for one
/// multiple root (a 5-fold root splits by about `eps^(1/5)` ≈ 7e-4).
const CLUSTER_REL: f64 = 2e-3;

/// A real polynomial `c[0] x^n + c[1] x^(n-1) + … + c[n]`.
///
/// Leading zeros are always trimmed; the zero polynomial is `[0.0]`.
///
/// ```
/// use formica_plant_sim::poly::Poly;
/// let p = Poly::new(vec![1.0, -3.0, 2.0]); // (x - 1)(x - 2)
/// assert_eq!(p.eval(3.0), 2.0);
/// let mut r: Vec<f64> = p.roots().iter().map(|z| z.re).collect();
/// r.sort_by(f64::total_cmp);
/// assert!((r[0] - 1.0).abs() < 1e-14 && (r[1] - 2.0).abs() < 1e-14);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Poly {
    coeffs: Vec<f64>,
}

impl Poly {
    /// A polynomial from coefficients, highest power first; leading zeros
    /// are trimmed and an empty list is the zero polynomial.
    pub fn new(coeffs: Vec<f64>) -> Self {
        let first = coeffs.iter().position(|&c| c != 0.0);
        match first {
            Some(0) => Poly { coeffs },
            Some(i) => Poly {
                coeffs: coeffs[i..].to_vec(),
            },
            None => Poly::zero(),
        }
    }

    /// The zero polynomial.
    pub fn zero() -> Self {
        Poly { coeffs: vec![0.0] }
    }

    /// The constant polynomial `c`.
    pub fn constant(c: f64) -> Self {
        Poly::new(vec![c])
    }

    /// The monomial `x`.
    pub fn x() -> Self {
        Poly {
            coeffs: vec![1.0, 0.0],
        }
    }

    /// The monic polynomial with these roots.
    ///
    /// Real coefficients are built from conjugate pairs: a root with positive
    /// imaginary part contributes the real quadratic `x² − 2 Re z x + |z|²`,
    /// a root with negative imaginary part is taken to be the conjugate of
    /// one already in the list and is skipped, and a real root contributes
    /// `x − z`. A list not closed under conjugation therefore gives the
    /// polynomial of its real roots and upper-half-plane roots (with their
    /// conjugates).
    pub fn from_roots(roots: &[Complex64]) -> Self {
        let mut p = Poly::constant(1.0);
        for z in roots {
            if z.im > 0.0 {
                p = &p * &Poly::new(vec![1.0, -2.0 * z.re, z.norm_sqr()]);
            } else if z.im == 0.0 {
                p = &p * &Poly::new(vec![1.0, -z.re]);
            }
        }
        p
    }

    /// Coefficients, highest power first (never empty).
    pub fn coeffs(&self) -> &[f64] {
        &self.coeffs
    }

    /// Degree; the zero polynomial has degree 0.
    pub fn degree(&self) -> usize {
        self.coeffs.len() - 1
    }

    /// Whether this is the zero polynomial.
    pub fn is_zero(&self) -> bool {
        self.coeffs.len() == 1 && self.coeffs[0] == 0.0
    }

    /// The coefficient of the highest power (0 for the zero polynomial).
    pub fn leading(&self) -> f64 {
        self.coeffs[0]
    }

    /// The constant term, `p(0)`.
    pub fn constant_term(&self) -> f64 {
        self.coeffs[self.coeffs.len() - 1]
    }

    /// The coefficient of `x^k` (0 beyond the degree).
    pub fn coeff_of_power(&self, k: usize) -> f64 {
        let n = self.degree();
        if k > n { 0.0 } else { self.coeffs[n - k] }
    }

    /// `p(x)` by Horner's rule.
    pub fn eval(&self, x: f64) -> f64 {
        self.coeffs.iter().fold(0.0, |acc, &c| acc * x + c)
    }

    /// `p(z)` by Horner's rule in complex arithmetic.
    pub fn eval_complex(&self, z: Complex64) -> Complex64 {
        self.coeffs
            .iter()
            .fold(Complex64::new(0.0, 0.0), |acc, &c| acc * z + c)
    }

    /// `(p(z), p'(z))` in one Horner pass.
    pub fn eval_with_derivative(&self, z: Complex64) -> (Complex64, Complex64) {
        let zero = Complex64::new(0.0, 0.0);
        let mut p = zero;
        let mut dp = zero;
        for &c in &self.coeffs {
            dp = dp * z + p;
            p = p * z + c;
        }
        (p, dp)
    }

    /// `Σ |c_k| |x|^k`: the size against which `p(x)` is small.
    pub(crate) fn magnitude_at(&self, x: f64) -> f64 {
        let ax = x.abs();
        self.coeffs.iter().fold(0.0, |acc, &c| acc * ax + c.abs())
    }

    /// The derivative.
    pub fn derivative(&self) -> Self {
        let n = self.degree();
        if n == 0 {
            return Poly::zero();
        }
        Poly::new(
            self.coeffs[..n]
                .iter()
                .enumerate()
                .map(|(i, &c)| c * (n - i) as f64)
                .collect(),
        )
    }

    /// `c · p`.
    pub fn scale(&self, c: f64) -> Self {
        Poly::new(self.coeffs.iter().map(|&a| a * c).collect())
    }

    /// The polynomial `p(-x)` (its roots negated).
    pub fn compose_neg(&self) -> Self {
        let n = self.degree();
        Poly::new(
            self.coeffs
                .iter()
                .enumerate()
                .map(|(i, &c)| if (n - i) % 2 == 1 { -c } else { c })
                .collect(),
        )
    }

    /// Divides by `(x − r)` with forward synthetic division; returns the
    /// quotient and the remainder `p(r)`. Forward deflation is numerically
    /// stable when the smallest roots are removed first.
    pub fn deflate(&self, r: f64) -> (Self, f64) {
        let n = self.degree();
        if n == 0 {
            return (Poly::zero(), self.coeffs[0]);
        }
        let mut q = Vec::with_capacity(n);
        let mut acc = 0.0;
        for &c in &self.coeffs[..n] {
            acc = acc * r + c;
            q.push(acc);
        }
        let rem = acc * r + self.coeffs[n];
        (Poly::new(q), rem)
    }

    /// All complex roots (with multiplicity), sorted by real part then
    /// imaginary part; conjugate pairs are exact conjugates and real roots
    /// have `im == 0.0`. The zero polynomial and constants have none.
    pub fn roots(&self) -> Vec<Complex64> {
        if self.degree() == 0 {
            return Vec::new();
        }
        // Exact roots at the origin: trailing zero coefficients.
        let trailing = self.coeffs.iter().rev().take_while(|&&c| c == 0.0).count();
        let core = Poly::new(self.coeffs[..self.coeffs.len() - trailing].to_vec());
        let mut roots = vec![Complex64::new(0.0, 0.0); trailing];
        roots.extend(core.roots_nonzero_constant());
        sort_roots(&mut roots);
        roots
    }

    /// Roots of a polynomial whose constant term is not zero.
    fn roots_nonzero_constant(&self) -> Vec<Complex64> {
        let c = &self.coeffs;
        match self.degree() {
            0 => Vec::new(),
            1 => vec![Complex64::new(-c[1] / c[0], 0.0)],
            2 => quadratic_roots(c[0], c[1], c[2]),
            _ => {
                let eig = companion_eigenvalues(c).unwrap_or_else(|| aberth_start(self));
                self.merge_multiple(self.polish_all(eig))
            }
        }
    }

    /// Newton-polishes eigenvalue estimates on this polynomial, keeping
    /// conjugate pairs exact and real roots real.
    fn polish_all(&self, eig: Vec<Complex64>) -> Vec<Complex64> {
        let n = self.degree();
        let mut out = Vec::with_capacity(n);
        for (i, &z) in eig.iter().enumerate() {
            // Newton must not wander to a neighbouring root: a step that goes
            // further than a third of the distance to the nearest other
            // estimate is refused.
            let nearest = eig
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, w)| (w - z).norm())
                .fold(f64::INFINITY, f64::min);
            let radius = nearest / 3.0;
            if z.im.abs() <= REAL_CLEAN_REL * z.norm() {
                let x = self.polish(Complex64::new(z.re, 0.0), radius);
                out.push(Complex64::new(x.re, 0.0));
            } else if z.im > 0.0 {
                let w = self.polish(z, radius);
                if w.im.abs() <= REAL_CLEAN_REL * w.norm() {
                    out.push(Complex64::new(w.re, 0.0));
                    out.push(Complex64::new(w.re, 0.0));
                } else {
                    let w = Complex64::new(w.re, w.im.abs());
                    out.push(w);
                    out.push(w.conj());
                }
            }
        }
        if out.len() == n {
            out
        } else {
            // The estimates were not conjugate-closed (should not happen for
            // a real matrix); polish every one of them independently.
            eig.iter().map(|&z| self.polish(z, f64::INFINITY)).collect()
        }
    }

    /// Repeated roots come out of the eigen-solver as a cluster split by
    /// about `eps^(1/m)` (a triple pole of `(s+1)^3` at 8e-6 error), and
    /// Newton cannot tighten it: `p'` vanishes there too. A cluster of `m`
    /// estimates is replaced by one root of multiplicity `m` — the simple
    /// root of `p^(m−1)` near their centroid — when `p` and its first
    /// `m − 1` derivatives all vanish there to rounding; distinct close
    /// roots fail that test and are kept as they were.
    fn merge_multiple(&self, roots: Vec<Complex64>) -> Vec<Complex64> {
        let n = roots.len();
        let mut taken = vec![false; n];
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            if taken[i] {
                continue;
            }
            let tol = CLUSTER_REL * roots[i].norm();
            // Single linkage: the estimates of one root need not all lie
            // within `tol` of the first one found.
            let mut members = vec![i];
            let mut k = 0;
            while k < members.len() {
                let z = roots[members[k]];
                for j in i + 1..n {
                    if !taken[j] && !members.contains(&j) && (roots[j] - z).norm() <= tol {
                        members.push(j);
                    }
                }
                k += 1;
            }
            let m = members.len();
            let merged = (m >= 2)
                .then(|| {
                    let centroid = members.iter().map(|&j| roots[j]).sum::<Complex64>() / m as f64;
                    let mut q = self.clone();
                    for _ in 1..m {
                        q = q.derivative();
                    }
                    let r = q.polish(centroid, tol);
                    let r = if r.im.abs() <= REAL_CLEAN_REL * r.norm() {
                        Complex64::new(r.re, 0.0)
                    } else {
                        r
                    };
                    self.vanishes_to_order(r, m).then_some(r)
                })
                .flatten();
            match merged {
                Some(r) => {
                    for &j in &members {
                        taken[j] = true;
                        out.push(r);
                    }
                }
                None => {
                    taken[i] = true;
                    out.push(roots[i]);
                }
            }
        }
        out
    }

    /// Whether `p`, `p'`, …, `p^(m−1)` all vanish at `z` within rounding.
    fn vanishes_to_order(&self, z: Complex64, m: usize) -> bool {
        let mut q = self.clone();
        let az = z.norm();
        for _ in 0..m {
            let size = q.magnitude_at(az);
            if q.eval_complex(z).norm() > 1e3 * f64::EPSILON * size {
                return false;
            }
            q = q.derivative();
        }
        true
    }

    /// Newton's method from `z`, accepting only steps that reduce `|p|` and
    /// stay within `radius` of the start.
    fn polish(&self, z0: Complex64, radius: f64) -> Complex64 {
        let mut z = z0;
        let (mut pz, _) = self.eval_with_derivative(z);
        for _ in 0..40 {
            if pz.norm() == 0.0 {
                break;
            }
            let (_, dp) = self.eval_with_derivative(z);
            if dp.norm() == 0.0 {
                break;
            }
            let step = pz / dp;
            let zn = z - step;
            if (zn - z0).norm() > radius {
                break;
            }
            let (pn, _) = self.eval_with_derivative(zn);
            if pn.norm() >= pz.norm() {
                break;
            }
            z = zn;
            pz = pn;
            if step.norm() <= 4.0 * f64::EPSILON * z.norm() {
                break;
            }
        }
        z
    }

    /// The signs of `p` on `(0, ∞)`: `points` are the candidate real positive
    /// roots (sorted, distinct) and `signs[i]` is the sign of `p` between
    /// `points[i-1]` and `points[i]` (`signs[0]` below the first point, the
    /// last above the last point), `-1`, `0` or `1`. A sign is `0` only where
    /// `|p|` is at rounding level (or `p` is the zero polynomial).
    pub fn positive_sign_pattern(&self) -> SignPattern {
        if self.is_zero() {
            return SignPattern {
                points: Vec::new(),
                signs: vec![0],
            };
        }
        let mut points: Vec<f64> = self
            .roots()
            .iter()
            .filter(|z| z.re > 0.0 && z.im >= 0.0 && z.im <= NEAR_REAL_REL * z.norm())
            .map(|z| z.re)
            .collect();
        points.sort_by(f64::total_cmp);
        points.dedup();
        let probes: Vec<f64> = if points.is_empty() {
            vec![1.0]
        } else {
            let mut v = Vec::with_capacity(points.len() + 1);
            v.push(points[0] / 2.0);
            v.extend(points.windows(2).map(|w| (w[0] * w[1]).sqrt()));
            v.push(points[points.len() - 1] * 2.0);
            v
        };
        let signs = probes.iter().map(|&x| self.sign_at(x)).collect();
        SignPattern { points, signs }
    }

    /// The sign of `p(x)`, `0` when it is within rounding of zero.
    pub fn sign_at(&self, x: f64) -> i8 {
        let v = self.eval(x);
        if v.abs() <= 1e3 * f64::EPSILON * self.magnitude_at(x) {
            0
        } else if v > 0.0 {
            1
        } else {
            -1
        }
    }

    /// The real positive roots where `p` changes sign (odd multiplicity),
    /// sorted. Near-real complex pairs from the eigen-solver are candidates
    /// only; a candidate without a sign change across it is not reported.
    ///
    /// ```
    /// use formica_plant_sim::poly::Poly;
    /// // (x - 1)(x - 2)^2 (x + 3): only 1 is a crossing.
    /// let p = &(&Poly::new(vec![1.0, -1.0]) * &Poly::new(vec![1.0, -4.0, 4.0]))
    ///     * &Poly::new(vec![1.0, 3.0]);
    /// let r = p.real_positive_roots();
    /// assert_eq!(r.len(), 1);
    /// assert!((r[0] - 1.0).abs() < 1e-12);
    /// ```
    pub fn real_positive_roots(&self) -> Vec<f64> {
        self.positive_sign_pattern().crossings()
    }

    /// Real roots in `[lo, hi]`, including near-real pairs (by their real
    /// part) without a sign check: for callers that only need candidates.
    pub fn near_real_roots_in(&self, lo: f64, hi: f64) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .roots()
            .iter()
            .filter(|z| z.im >= 0.0 && z.im <= NEAR_REAL_REL * z.norm().max(1e-300))
            .map(|z| z.re)
            .filter(|&x| x >= lo && x <= hi)
            .collect();
        v.sort_by(f64::total_cmp);
        v.dedup();
        v
    }
}

/// Signs of a polynomial on `(0, ∞)`; see [`Poly::positive_sign_pattern`].
#[derive(Debug, Clone, PartialEq)]
pub struct SignPattern {
    /// Candidate real positive roots, sorted and distinct.
    pub points: Vec<f64>,
    /// `points.len() + 1` signs, one per open interval between the points.
    pub signs: Vec<i8>,
}

impl SignPattern {
    /// The points across which the sign flips between `-1` and `1`.
    pub fn crossings(&self) -> Vec<f64> {
        let mut out = Vec::new();
        // Walk the intervals, carrying the last non-zero sign, so a flip
        // across a zero-sign interval between two close candidates is still
        // one crossing (at the first candidate after the last non-zero sign).
        let mut last: Option<(i8, usize)> = None;
        for (i, &s) in self.signs.iter().enumerate() {
            if s == 0 {
                continue;
            }
            if let Some((ls, li)) = last
                && ls != s
            {
                out.push(self.points[li]);
            }
            last = Some((s, i));
        }
        out
    }

    /// The points where the sign does not change but the polynomial touches
    /// zero (an even-multiplicity root), within rounding.
    pub fn touches(&self, p: &Poly) -> Vec<f64> {
        let crossings = self.crossings();
        self.points
            .iter()
            .copied()
            .filter(|x| !crossings.contains(x) && p.sign_at(*x) == 0)
            .collect()
    }
}

impl Add for &Poly {
    type Output = Poly;
    fn add(self, rhs: &Poly) -> Poly {
        let n = self.coeffs.len().max(rhs.coeffs.len());
        let mut out = vec![0.0; n];
        for (dst, &c) in out[n - self.coeffs.len()..].iter_mut().zip(&self.coeffs) {
            *dst += c;
        }
        for (dst, &c) in out[n - rhs.coeffs.len()..].iter_mut().zip(&rhs.coeffs) {
            *dst += c;
        }
        Poly::new(out)
    }
}

impl Sub for &Poly {
    type Output = Poly;
    fn sub(self, rhs: &Poly) -> Poly {
        self + &(-rhs)
    }
}

impl Neg for &Poly {
    type Output = Poly;
    fn neg(self) -> Poly {
        self.scale(-1.0)
    }
}

impl Mul for &Poly {
    type Output = Poly;
    fn mul(self, rhs: &Poly) -> Poly {
        let mut out = vec![0.0; self.coeffs.len() + rhs.coeffs.len() - 1];
        for (i, &a) in self.coeffs.iter().enumerate() {
            for (j, &b) in rhs.coeffs.iter().enumerate() {
                out[i + j] += a * b;
            }
        }
        Poly::new(out)
    }
}

/// Sorts roots by real part, then imaginary part.
pub fn sort_roots(roots: &mut [Complex64]) {
    roots.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
}

/// Roots of `a x² + b x + c` without cancellation (`c ≠ 0`).
fn quadratic_roots(a: f64, b: f64, c: f64) -> Vec<Complex64> {
    let disc = b * b - 4.0 * a * c;
    if disc >= 0.0 {
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let q = if q == 0.0 { -0.5 * disc.sqrt() } else { q };
        let (r1, r2) = (q / a, c / q);
        vec![Complex64::new(r1, 0.0), Complex64::new(r2, 0.0)]
    } else {
        let re = -b / (2.0 * a);
        let im = (-disc).sqrt() / (2.0 * a.abs());
        vec![Complex64::new(re, im), Complex64::new(re, -im)]
    }
}

/// Eigenvalues of the balanced companion matrix of `c` (degree ≥ 1), or
/// `None` when the Schur iteration does not converge.
fn companion_eigenvalues(c: &[f64]) -> Option<Vec<Complex64>> {
    let n = c.len() - 1;
    let mut m = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        m[(0, j)] = -c[j + 1] / c[0];
    }
    for i in 1..n {
        m[(i, i - 1)] = 1.0;
    }
    eigenvalues(m)
}

/// Complex eigenvalues of a real square matrix after diagonal balancing, or
/// `None` when the Schur iteration does not converge in a bounded number of
/// sweeps (nalgebra's unbounded variant could spin forever on bad input).
pub fn eigenvalues(mut m: DMatrix<f64>) -> Option<Vec<Complex64>> {
    if m.nrows() == 0 {
        return Some(Vec::new());
    }
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    balance(&mut m);
    let schur = nalgebra::linalg::Schur::try_new(m, f64::EPSILON, 10_000)?;
    let ev = schur.complex_eigenvalues();
    Some(ev.iter().copied().collect())
}

/// Spectral radius of a real square matrix (`None` when the eigen-solver
/// fails or the matrix is not finite).
pub fn spectral_radius(m: &DMatrix<f64>) -> Option<f64> {
    eigenvalues(m.clone()).map(|ev| ev.iter().map(|z| z.norm()).fold(0.0, f64::max))
}

/// Parlett–Reinsch balancing by powers of two: a diagonal similarity that
/// makes row and column norms comparable, so eigenvalues of matrices with
/// entries spanning many decades (companion matrices of the paper's plants
/// go from 1 to 5·10⁴) come out with small relative error.
fn balance(m: &mut DMatrix<f64>) {
    const RADIX: f64 = 2.0;
    let n = m.nrows();
    for _ in 0..100 {
        let mut done = true;
        for i in 0..n {
            let mut col = 0.0;
            let mut row = 0.0;
            for j in 0..n {
                if j != i {
                    col += m[(j, i)].abs();
                    row += m[(i, j)].abs();
                }
            }
            if col == 0.0 || row == 0.0 {
                continue;
            }
            let sum = col + row;
            let mut f = 1.0;
            let mut c = col;
            while c < row / RADIX {
                f *= RADIX;
                c *= RADIX * RADIX;
            }
            while c > row * RADIX {
                f /= RADIX;
                c /= RADIX * RADIX;
            }
            // `c` now holds the column norm times f²: after the similarity
            // the column grows by f and the row shrinks by f.
            if (c + row) / f < 0.95 * sum {
                done = false;
                for j in 0..n {
                    m[(i, j)] /= f;
                    m[(j, i)] *= f;
                }
            }
        }
        if done {
            break;
        }
    }
}

/// Starting points for Aberth–Ehrlich iteration on a circle of the Fujiwara
/// radius, then the iteration itself: the fallback when the companion
/// eigen-solver does not converge.
fn aberth_start(p: &Poly) -> Vec<Complex64> {
    let c = p.coeffs();
    let n = p.degree();
    let radius = (1..=n)
        .map(|k| (c[k] / c[0]).abs().powf(1.0 / k as f64))
        .fold(0.0, f64::max)
        .max(1e-3);
    let mut z: Vec<Complex64> = (0..n)
        .map(|k| {
            Complex64::from_polar(
                radius,
                0.4 + 2.0 * core::f64::consts::PI * k as f64 / n as f64,
            )
        })
        .collect();
    for _ in 0..500 {
        let mut moved = 0.0f64;
        for i in 0..n {
            let (pv, dp) = p.eval_with_derivative(z[i]);
            if pv.norm() == 0.0 {
                continue;
            }
            let ratio = pv / dp;
            let sum: Complex64 = (0..n)
                .filter(|&j| j != i)
                .map(|j| Complex64::new(1.0, 0.0) / (z[i] - z[j]))
                .sum();
            let w = ratio / (Complex64::new(1.0, 0.0) - ratio * sum);
            if w.is_finite() {
                z[i] -= w;
                moved = moved.max(w.norm() / z[i].norm().max(1e-300));
            }
        }
        if moved < 1e-15 {
            break;
        }
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(re: f64, im: f64) -> Complex64 {
        Complex64::new(re, im)
    }

    #[test]
    fn trims_and_degrees() {
        let p = Poly::new(vec![0.0, 0.0, 2.0, 1.0]);
        assert_eq!(p.coeffs(), &[2.0, 1.0]);
        assert_eq!(p.degree(), 1);
        assert!(Poly::new(vec![]).is_zero());
        assert!(Poly::new(vec![0.0, 0.0]).is_zero());
        assert_eq!(p.coeff_of_power(0), 1.0);
        assert_eq!(p.coeff_of_power(1), 2.0);
        assert_eq!(p.coeff_of_power(5), 0.0);
    }

    #[test]
    fn arithmetic() {
        let a = Poly::new(vec![1.0, 2.0]);
        let b = Poly::new(vec![1.0, -2.0]);
        assert_eq!((&a * &b).coeffs(), &[1.0, 0.0, -4.0]);
        assert_eq!((&a + &b).coeffs(), &[2.0, 0.0]);
        assert_eq!((&a - &a).coeffs(), &[0.0]);
        assert_eq!(
            Poly::new(vec![3.0, 2.0, 1.0]).derivative().coeffs(),
            &[6.0, 2.0]
        );
        assert_eq!(
            Poly::new(vec![1.0, 2.0, 3.0, 4.0]).compose_neg().coeffs(),
            &[-1.0, 2.0, -3.0, 4.0]
        );
        let z = c(0.5, 2.0);
        let p = Poly::new(vec![1.0, 2.0, 3.0]);
        let (v, d) = p.eval_with_derivative(z);
        assert!((v - (z * z + z * 2.0 + 3.0)).norm() < 1e-14);
        assert!((d - (z * 2.0 + 2.0)).norm() < 1e-14);
    }

    #[test]
    fn roots_at_origin_are_exact() {
        let p = Poly::new(vec![1.0, 10.0, 0.0]);
        let r = p.roots();
        assert_eq!(r, vec![c(-10.0, 0.0), c(0.0, 0.0)]);
    }

    #[test]
    fn roots_of_a_lightly_damped_quartic() {
        let want = [
            c(-43.0, 229.0),
            c(-43.0, -229.0),
            c(-0.55, 0.0),
            c(-0.05, 0.0),
        ];
        let p = Poly::from_roots(&want);
        let got = p.roots();
        assert_eq!(got.len(), 4);
        for w in want {
            assert!(
                got.iter().any(|g| (g - w).norm() < 1e-10 * w.norm()),
                "{w} not in {got:?}"
            );
        }
        // Conjugates are exact.
        let upper: Vec<_> = got.iter().filter(|z| z.im > 0.0).collect();
        assert!(upper.iter().all(|z| got.contains(&z.conj())));
    }

    #[test]
    fn quadratic_without_cancellation() {
        let r = Poly::new(vec![1.0, -1e8, 1.0]).roots();
        assert!((r[0].re - 1e-8).abs() < 1e-22);
        assert!((r[1].re - 1e8).abs() < 1e-6);
    }

    #[test]
    fn sign_pattern_reports_only_crossings() {
        // (x-1)(x-2)^2 and a pair 5 ± 1e-7 j that never crosses.
        let p = Poly::from_roots(&[
            c(1.0, 0.0),
            c(2.0, 0.0),
            c(2.0, 0.0),
            c(5.0, 1e-7),
            c(5.0, -1e-7),
        ]);
        let pattern = p.positive_sign_pattern();
        assert_eq!(pattern.crossings().len(), 1);
        assert!((pattern.crossings()[0] - 1.0).abs() < 1e-9);
        let touches = pattern.touches(&p);
        assert!(
            touches.iter().any(|t| (t - 2.0).abs() < 1e-6),
            "{touches:?}"
        );
    }

    #[test]
    fn eigenvalues_of_rotation() {
        let m = DMatrix::from_row_slice(2, 2, &[0.0, -1.0, 1.0, 0.0]);
        assert!((spectral_radius(&m).unwrap() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn aberth_fallback_finds_roots() {
        let p = Poly::from_roots(&[c(-1.0, 0.0), c(-2.0, 3.0), c(-2.0, -3.0), c(4.0, 0.0)]);
        let z = aberth_start(&p);
        for w in [c(-1.0, 0.0), c(-2.0, 3.0), c(4.0, 0.0)] {
            assert!(z.iter().any(|g| (g - w).norm() < 1e-9), "{w} not in {z:?}");
        }
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        proptest! {
            #![proptest_config(ProptestConfig { cases: 64, failure_persistence: None, ..ProptestConfig::default() })]

            #[test]
            fn chosen_stable_roots_come_back(
                real in prop::collection::vec(-50.0..-0.01f64, 0..4),
                pairs in prop::collection::vec((-30.0..-0.01f64, 0.05..300.0f64), 0..3),
            ) {
                let mut want: Vec<Complex64> = real.iter().map(|&r| c(r, 0.0)).collect();
                for (re, im) in pairs {
                    want.push(c(re, im));
                    want.push(c(re, -im));
                }
                // Well separated roots only: the accuracy of clustered roots is
                // limited by the polynomial itself, not by the solver.
                for (i, a) in want.iter().enumerate() {
                    for b in &want[i + 1..] {
                        prop_assume!((a - b).norm() > 0.05 * a.norm().max(b.norm()));
                    }
                }
                let tf = crate::tf::TransferFunction::from_polys(
                    Poly::constant(1.0),
                    Poly::from_roots(&want),
                ).unwrap();
                let got = tf.poles();
                prop_assert_eq!(got.len(), want.len());
                for w in &want {
                    prop_assert!(
                        got.iter().any(|g| (g - w).norm() <= 1e-7 * w.norm()),
                        "{} not in {:?}", w, got
                    );
                }
                prop_assert!(tf.is_stable());
            }
        }
    }

    #[test]
    fn repeated_roots_come_out_exact() {
        // (s + 1)^3 came out with 8e-6 error.
        let p = Poly::from_roots(&[c(-1.0, 0.0); 3]);
        for r in p.roots() {
            assert!((r - c(-1.0, 0.0)).norm() < 1e-9, "{r}");
        }
        // (s^2 + 2s + 5)^2: a double complex pair.
        let pair = Poly::new(vec![1.0, 2.0, 5.0]);
        let q = &pair * &pair;
        let r = q.roots();
        assert_eq!(r.len(), 4);
        for z in r {
            let want = c(-1.0, 2.0 * z.im.signum());
            assert!((z - want).norm() < 1e-9, "{z}");
        }
        // (s + 1)^5 · (s + 3).
        let p = &Poly::from_roots(&[c(-1.0, 0.0); 5]) * &Poly::new(vec![1.0, 3.0]);
        let r = p.roots();
        assert_eq!(
            r.iter()
                .filter(|z| (**z - c(-1.0, 0.0)).norm() < 1e-9)
                .count(),
            5,
            "{r:?}"
        );
        // Close but distinct roots stay distinct.
        let p = Poly::from_roots(&[c(-1.0, 0.0), c(-1.0001, 0.0), c(-2.0, 0.0)]);
        let mut r: Vec<f64> = p.roots().iter().map(|z| z.re).collect();
        r.sort_by(f64::total_cmp);
        assert!(
            (r[1] + 1.0001).abs() < 1e-9 && (r[2] + 1.0).abs() < 1e-9,
            "{r:?}"
        );
    }
}
