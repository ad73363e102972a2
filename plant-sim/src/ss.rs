//! State-space realisations and their exact zero-order-hold discretisation.
//!
//! A plant is simulated as `x[k+1] = Ad x[k] + Bd u[k]`, `y[k] = C x[k] + D u[k]`
//! with `Ad = e^{A dt}` and `Bd = ∫₀^dt e^{Aτ} dτ B`, both read off one matrix
//! exponential of the augmented matrix `[[A, B], [0, 0]]·dt`. ZOH is exact for
//! a set point held over the tick (which is what the runtime does) and keeps
//! the damping of the paper's lightly damped resonance, unlike Tustin.

use nalgebra::{DMatrix, DVector, RowDVector};

use crate::poly::{Complex64, Poly};
use crate::tf::TransferFunction;

/// A time step that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("time step {dt} s is not usable (it must be finite and > 0, e.g. 0.01)")]
pub struct InvalidDt {
    /// The rejected step in seconds.
    pub dt: f64,
}

/// Checks a time step.
pub fn check_dt(dt: f64) -> Result<f64, InvalidDt> {
    if dt.is_finite() && dt > 0.0 {
        Ok(dt)
    } else {
        Err(InvalidDt { dt })
    }
}

/// A continuous SISO realisation `ẋ = A x + B u`, `y = C x + D u`.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    a: DMatrix<f64>,
    b: DVector<f64>,
    c: RowDVector<f64>,
    d: f64,
}

impl StateSpace {
    /// Builds a realisation from its matrices; `None` if the shapes disagree.
    pub fn new(a: DMatrix<f64>, b: DVector<f64>, c: RowDVector<f64>, d: f64) -> Option<Self> {
        let n = a.nrows();
        (a.ncols() == n && b.len() == n && c.len() == n).then_some(StateSpace { a, b, c, d })
    }

    /// Controllable canonical form of a transfer function. With the monic
    /// `D(s) = s^n + a₁ s^{n−1} + … + aₙ` and `N(s) = d·D(s) + b₁ s^{n−1} + … + bₙ`:
    /// `A` has first row `[−a₁ … −aₙ]` and ones on its subdiagonal,
    /// `B = e₁`, `C = [b₁ … bₙ]`, `D = d` (non-zero only when biproper).
    pub fn controllable(tf: &TransferFunction) -> Self {
        let den = tf.den().coeffs();
        let n = tf.order();
        let d = tf.direct_term();
        let residual = tf.num() - &tf.den().scale(d);
        let mut a = DMatrix::zeros(n, n);
        for j in 0..n {
            a[(0, j)] = -den[j + 1];
        }
        for i in 1..n {
            a[(i, i - 1)] = 1.0;
        }
        let mut b = DVector::zeros(n);
        if n > 0 {
            b[0] = 1.0;
        }
        let c = RowDVector::from_fn(n, |_, j| residual.coeff_of_power(n - 1 - j));
        StateSpace { a, b, c, d }
    }

    /// Observable canonical form: the transpose (dual) of the controllable one.
    pub fn observable(tf: &TransferFunction) -> Self {
        let s = Self::controllable(tf);
        StateSpace {
            a: s.a.transpose(),
            b: s.c.transpose(),
            c: s.b.transpose(),
            d: s.d,
        }
    }

    /// Number of states.
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// `A`.
    pub fn a(&self) -> &DMatrix<f64> {
        &self.a
    }

    /// `B` (a column).
    pub fn b(&self) -> &DVector<f64> {
        &self.b
    }

    /// `C` (a row).
    pub fn c(&self) -> &RowDVector<f64> {
        &self.c
    }

    /// `D`.
    pub fn d(&self) -> f64 {
        self.d
    }

    /// `C (sI − A)⁻¹ B + D`; `None` at an eigenvalue of `A`.
    pub fn eval(&self, s: Complex64) -> Option<Complex64> {
        resolvent_gain(&self.a, &self.b, &self.c, self.d, s)
    }

    /// Exact zero-order-hold discretisation at step `dt`.
    pub fn discretize_zoh(&self, dt: f64) -> Result<DiscreteStateSpace, InvalidDt> {
        let dt = check_dt(dt)?;
        let (ad, bd) = zoh_matrices(&self.a, &self.b, dt);
        Ok(DiscreteStateSpace {
            ad,
            bd,
            c: self.c.clone(),
            d: self.d,
            dt,
        })
    }
}

/// `(e^{A h}, ∫₀^h e^{Aτ} dτ B)` from one exponential of `[[A, B], [0, 0]]·h`.
pub(crate) fn zoh_matrices(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    h: f64,
) -> (DMatrix<f64>, DVector<f64>) {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(&(a * h));
    m.view_mut((0, n), (n, 1)).copy_from(&(b * h));
    let e = m.exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, 1)).column(0).into_owned(),
    )
}

fn resolvent_gain(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    c: &RowDVector<f64>,
    d: f64,
    s: Complex64,
) -> Option<Complex64> {
    let n = a.nrows();
    if n == 0 {
        return Some(Complex64::new(d, 0.0));
    }
    let m = DMatrix::<Complex64>::from_fn(n, n, |i, j| {
        let diag = if i == j { s } else { Complex64::new(0.0, 0.0) };
        diag - a[(i, j)]
    });
    let rhs = DVector::<Complex64>::from_fn(n, |i, _| Complex64::new(b[i], 0.0));
    let x = m.lu().solve(&rhs)?;
    let y: Complex64 = (0..n).map(|i| x[i] * c[i]).sum();
    let g = y + d;
    g.is_finite().then_some(g)
}

/// A discrete SISO plant `x⁺ = Ad x + Bd u`, `y = C x + D u`, step `dt`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteStateSpace {
    ad: DMatrix<f64>,
    bd: DVector<f64>,
    c: RowDVector<f64>,
    d: f64,
    dt: f64,
}

/// Row-major copies of a [`DiscreteStateSpace`], for runtimes that step
/// many plants out of flat arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatDiscrete {
    /// Number of states `n`.
    pub n: usize,
    /// `Ad`, `n·n` values, row-major: `ad[i*n + j] = Ad[i][j]`.
    pub ad: Vec<f64>,
    /// `Bd`, `n` values.
    pub bd: Vec<f64>,
    /// `C`, `n` values.
    pub c: Vec<f64>,
    /// `D`.
    pub d: f64,
    /// Step in seconds.
    pub dt: f64,
}

impl DiscreteStateSpace {
    /// Number of states.
    pub fn order(&self) -> usize {
        self.ad.nrows()
    }

    /// `Ad = e^{A dt}`.
    pub fn ad(&self) -> &DMatrix<f64> {
        &self.ad
    }

    /// `Bd = ∫₀^dt e^{Aτ} dτ B`.
    pub fn bd(&self) -> &DVector<f64> {
        &self.bd
    }

    /// `C`.
    pub fn c(&self) -> &RowDVector<f64> {
        &self.c
    }

    /// `D`.
    pub fn d(&self) -> f64 {
        self.d
    }

    /// The step in seconds.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Row-major copies of all matrices.
    pub fn to_flat(&self) -> FlatDiscrete {
        let n = self.order();
        FlatDiscrete {
            n,
            ad: (0..n * n).map(|k| self.ad[(k / n, k % n)]).collect(),
            bd: self.bd.iter().copied().collect(),
            c: self.c.iter().copied().collect(),
            d: self.d,
            dt: self.dt,
        }
    }

    /// `G(z) = C (zI − Ad)⁻¹ Bd + D`; `None` at an eigenvalue of `Ad`.
    pub fn eval(&self, z: Complex64) -> Option<Complex64> {
        resolvent_gain(&self.ad, &self.bd, &self.c, self.d, z)
    }

    /// One tick: returns `y = C x + D u` for the state at the *start* of the
    /// tick (the measurement the controller sees together with `u`), then
    /// advances `x ← Ad x + Bd u`. Does not allocate.
    ///
    /// # Panics
    /// If `x.len() != self.order()` or `scratch.len() < self.order()`
    /// (a wiring bug, caught on the first tick).
    ///
    /// ```
    /// use formica_plant_sim::{models, ss::StateSpace};
    /// let plant = StateSpace::controllable(&models::named("ugv-yaw").unwrap())
    ///     .discretize_zoh(0.01).unwrap();
    /// let (mut x, mut scratch) = ([0.0; 2], [0.0; 2]);
    /// let mut y = 0.0;
    /// for _ in 0..1000 {
    ///     y = plant.step(&mut x, 1.0, &mut scratch); // 1 rad/s yaw-rate set point
    /// }
    /// // After ~10 s the yaw is about 10 − τ = 9.9 rad (one tick behind).
    /// assert!((y - (9.99 - 0.1)).abs() < 1e-3);
    /// ```
    pub fn step(&self, x: &mut [f64], u: f64, scratch: &mut [f64]) -> f64 {
        let n = self.order();
        assert_eq!(x.len(), n, "state length must equal the plant order");
        assert!(scratch.len() >= n, "scratch must hold the plant order");
        let mut y = self.d * u;
        for (j, &xj) in x.iter().enumerate() {
            y += self.c[j] * xj;
        }
        for (i, out) in scratch[..n].iter_mut().enumerate() {
            let mut acc = self.bd[i] * u;
            for (j, &xj) in x.iter().enumerate() {
                acc += self.ad[(i, j)] * xj;
            }
            *out = acc;
        }
        x.copy_from_slice(&scratch[..n]);
        y
    }
}

/// A discrete transfer function `Nd(z) / Dd(z)` (coefficients in `z`,
/// highest power first; `Dd` monic).
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteTf {
    /// `Nd(z)`.
    pub num: Poly,
    /// `Dd(z)`, monic.
    pub den: Poly,
    /// The roots of `Dd`: `e^{pᵢ dt}` for each continuous pole `pᵢ`.
    pub poles: Vec<Complex64>,
}

impl DiscreteTf {
    /// `Dd(z)` as the product `Π (z − zᵢ)`: exact zero at a pole (an
    /// integrator's `z = 1`), where Horner on expanded coefficients would
    /// leave rounding noise.
    pub fn den_at(&self, z: Complex64) -> Complex64 {
        self.poles.iter().map(|p| z - p).product()
    }

    /// `Nd(z) / Dd(z)`.
    pub fn eval(&self, z: Complex64) -> Complex64 {
        self.num.eval_complex(z) / self.den_at(z)
    }
}

/// The exact ZOH transfer function of `tf` at step `dt`.
///
/// `Dd(z) = Π (z − e^{pᵢ dt})` over the continuous poles (exact for ZOH), and
/// `Nd(z) = G(z)·Dd(z)` sampled at `n + 1` points on the unit circle and
/// interpolated by an inverse DFT, which is perfectly conditioned. The
/// points are rotated away from the eigenvalues of `Ad` (an integrator puts
/// one exactly at `z = 1`).
pub fn zoh_transfer_function(tf: &TransferFunction, dt: f64) -> Result<DiscreteTf, InvalidDt> {
    let dt = check_dt(dt)?;
    let plant = StateSpace::controllable(tf).discretize_zoh(dt)?;
    let poles_z: Vec<Complex64> = tf.poles().iter().map(|p| (p * dt).exp()).collect();
    // Keep the conjugate structure exact (a pole `re + 0j` maps to a real z).
    let den = Poly::from_roots(&poles_z);
    let n = tf.order();
    let m = n + 1;
    let base = 2.0 * core::f64::consts::PI / m as f64;
    // Pick the rotation whose nearest sample point is furthest from any pole.
    let phase = (0..16)
        .map(|k| base * (k as f64 + 0.5) / 16.0)
        .max_by(|&a, &b| {
            let clearance = |phi: f64| {
                (0..m)
                    .flat_map(|k| {
                        let z = Complex64::from_polar(1.0, phi + base * k as f64);
                        poles_z.iter().map(move |p| (z - p).norm())
                    })
                    .fold(f64::INFINITY, f64::min)
            };
            clearance(a).total_cmp(&clearance(b))
        })
        .unwrap_or(0.5 * base);
    let samples: Vec<(Complex64, Complex64)> = (0..m)
        .map(|k| {
            let z = Complex64::from_polar(1.0, phase + base * k as f64);
            let g = plant.eval(z).unwrap_or(Complex64::new(0.0, 0.0));
            (z, g * den.eval_complex(z))
        })
        .collect();
    // Coefficient of z^j: (1/m) Σ_k Nd(z_k) z_k^{−j}.
    let mut by_power = vec![0.0; m];
    for (j, coeff) in by_power.iter_mut().enumerate() {
        let s: Complex64 = samples.iter().map(|(z, v)| v * z.powi(-(j as i32))).sum();
        *coeff = s.re / m as f64;
    }
    // The z^n coefficient is exactly D (the adjugate term has degree < n
    // and Dd is monic); interpolation would leave rounding noise there,
    // which reads as a spurious root at infinity.
    by_power[n] = plant.d();
    by_power.reverse();
    Ok(DiscreteTf {
        num: Poly::new(by_power),
        den,
        poles: poles_z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models;

    #[test]
    fn realisations_reproduce_the_transfer_function() {
        for name in models::MODEL_NAMES {
            let tf = models::named(name).unwrap();
            for ss in [StateSpace::controllable(&tf), StateSpace::observable(&tf)] {
                for s in [Complex64::new(0.3, 2.0), Complex64::new(-1.0, 150.0)] {
                    let want = tf.eval(s);
                    let got = ss.eval(s).unwrap();
                    assert!(
                        (got - want).norm() <= 1e-9 * want.norm(),
                        "{name} at {s}: {got} vs {want}"
                    );
                }
            }
        }
        let biproper = TransferFunction::parse("2 1", "1 3").unwrap();
        let ss = StateSpace::controllable(&biproper);
        assert_eq!(ss.d(), 2.0);
        let s = Complex64::new(0.0, 1.0);
        assert!((ss.eval(s).unwrap() - biproper.eval(s)).norm() < 1e-14);
    }

    #[test]
    fn zoh_of_a_first_order_lag_is_exact() {
        // 1/(s+1): Ad = e^{-dt}, Bd = 1 - e^{-dt}.
        let tf = TransferFunction::parse("1", "1 1").unwrap();
        let d = StateSpace::controllable(&tf).discretize_zoh(0.1).unwrap();
        assert!((d.ad()[(0, 0)] - (-0.1f64).exp()).abs() < 1e-15);
        assert!((d.bd()[0] - (1.0 - (-0.1f64).exp())).abs() < 1e-15);
        assert!(StateSpace::controllable(&tf).discretize_zoh(0.0).is_err());
        assert!(
            StateSpace::controllable(&tf)
                .discretize_zoh(f64::NAN)
                .is_err()
        );
    }

    #[test]
    fn flat_copies_are_row_major() {
        let tf = models::named("ugv-x").unwrap();
        let d = StateSpace::controllable(&tf).discretize_zoh(0.01).unwrap();
        let flat = d.to_flat();
        assert_eq!(flat.n, 4);
        for i in 0..4 {
            for j in 0..4 {
                assert_eq!(flat.ad[i * 4 + j], d.ad()[(i, j)]);
            }
        }
        assert_eq!(flat.bd[2], d.bd()[2]);
        assert_eq!(flat.c[3], d.c()[3]);
    }

    #[test]
    fn step_follows_the_output_convention() {
        let tf = TransferFunction::parse("1", "1 1").unwrap();
        let d = StateSpace::controllable(&tf).discretize_zoh(0.5).unwrap();
        let mut x = [0.0];
        let mut scratch = [0.0];
        assert_eq!(d.step(&mut x, 1.0, &mut scratch), 0.0);
        let y1 = d.step(&mut x, 1.0, &mut scratch);
        assert!((y1 - (1.0 - (-0.5f64).exp())).abs() < 1e-15);
    }

    #[test]
    fn discrete_tf_matches_the_state_space() {
        for name in models::MODEL_NAMES {
            let tf = models::named(name).unwrap();
            for dt in [0.001, 0.01, 0.05] {
                let dtf = zoh_transfer_function(&tf, dt).unwrap();
                let d = StateSpace::controllable(&tf).discretize_zoh(dt).unwrap();
                for z in [
                    Complex64::new(0.3, 0.7),
                    Complex64::new(-1.2, 0.1),
                    Complex64::new(2.0, 0.0),
                ] {
                    let want = d.eval(z).unwrap();
                    let got = dtf.num.eval_complex(z) / dtf.den.eval_complex(z);
                    assert!(
                        (got - want).norm() <= 1e-8 * want.norm().max(1e-12),
                        "{name} dt {dt} at {z}: {got} vs {want}"
                    );
                }
            }
        }
    }
}
