//! Proper real-rational transfer functions `P(s) = N(s) / D(s)`.
//!
//! A transfer function is validated once, at construction: finite
//! coefficients, a denominator whose written leading coefficient is not zero,
//! and `deg N ≤ deg D`. After that nothing about it can fail.

use core::fmt;

use crate::poly::{Complex64, Poly};

/// Which polynomial of a transfer function an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The numerator `N(s)`.
    Numerator,
    /// The denominator `D(s)`.
    Denominator,
}

impl fmt::Display for Part {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Part::Numerator => "numerator",
            Part::Denominator => "denominator",
        })
    }
}

/// Why a transfer function could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    /// A token is not a number.
    #[error(
        "{part} coefficient {index} '{token}' is not a number (write coefficients highest power first, separated by spaces or commas, e.g. \"1 2.5 -3\")"
    )]
    NotANumber {
        /// Numerator or denominator.
        part: Part,
        /// 1-based position of the token.
        index: usize,
        /// The token as written.
        token: String,
    },
    /// A coefficient is infinite or NaN.
    #[error(
        "{part} coefficient {index} is {value}, not a finite number (write plain numbers such as 1e6)"
    )]
    NonFinite {
        /// Numerator or denominator.
        part: Part,
        /// 1-based position of the coefficient.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// No coefficients at all.
    #[error(
        "{part} has no coefficients (write them highest power first, e.g. \"1 2 3\" for s^2 + 2s + 3)"
    )]
    Empty {
        /// Numerator or denominator.
        part: Part,
    },
    /// Every denominator coefficient is zero.
    #[error(
        "denominator is zero (every coefficient is 0); a plant needs a non-zero denominator, e.g. \"1 1\" for s + 1"
    )]
    ZeroDenominator,
    /// The written leading denominator coefficient is zero.
    #[error(
        "denominator leading coefficient is 0 (in \"{written}\"); write the highest power's coefficient first and drop leading zeros"
    )]
    ZeroLeadingDenominator {
        /// The denominator as written.
        written: String,
    },
    /// The denominator's degree is above [`MAX_DEGREE`].
    #[error(
        "degree {degree} is above {MAX_DEGREE}: the roots of a polynomial that long are numerical noise in double precision (a repeated pole of multiplicity m is only good to about eps^(1/m)); factor the plant into smaller loops"
    )]
    TooHigh {
        /// Degree of the denominator.
        degree: usize,
    },
    /// A coefficient's magnitude is outside what the analysis resolves.
    #[error(
        "{part} coefficient {index} is {value:e}: non-zero coefficients must have magnitudes in [1e-150, 1e150] (squares and products of larger ones overflow to infinity, and the verdict would be wrong); rescale s or the gain"
    )]
    OutOfRange {
        /// Numerator or denominator.
        part: Part,
        /// 1-based position of the coefficient.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// `deg N > deg D`.
    #[error(
        "improper transfer function: numerator degree {num_degree} exceeds denominator degree {den_degree} (a physical plant has deg N <= deg D)"
    )]
    Improper {
        /// Degree of the numerator.
        num_degree: usize,
        /// Degree of the denominator.
        den_degree: usize,
    },
}

impl TfError {
    /// The polynomial the error is about (`Improper` is blamed on the
    /// numerator: it is the one that is too long).
    pub fn part(&self) -> Part {
        match self {
            TfError::NotANumber { part, .. }
            | TfError::NonFinite { part, .. }
            | TfError::OutOfRange { part, .. }
            | TfError::Empty { part } => *part,
            TfError::ZeroDenominator
            | TfError::ZeroLeadingDenominator { .. }
            | TfError::TooHigh { .. } => Part::Denominator,
            TfError::Improper { .. } => Part::Numerator,
        }
    }
}

/// A proper SISO transfer function with real coefficients.
///
/// The denominator is stored monic (`D(s) = s^n + …`) with the numerator
/// scaled to match; the coefficients as given are kept too, so `P(0)` and
/// the display use the user's numbers with a single rounding.
///
/// ```
/// use formica_plant_sim::tf::TransferFunction;
/// let p = TransferFunction::parse("-0.043 5.16 -1860.11 54489.05",
///                                 "1, 86.155, 54490.53, 29510.63, 1481.6").unwrap();
/// assert!((p.dc_gain().unwrap() - 36.7772).abs() < 1e-4);
/// assert!(p.is_stable() && p.is_strictly_proper());
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    num: Poly,
    den: Poly,
    given_num: Poly,
    given_den: Poly,
}

impl TransferFunction {
    /// Builds `N(s)/D(s)` from coefficients, highest power first.
    ///
    /// Numerator leading zeros are dropped ("0 1 2" is `s + 2`); a zero
    /// written first in the denominator is an error, because it usually
    /// means a coefficient is missing or misplaced.
    pub fn new(num: &[f64], den: &[f64]) -> Result<Self, TfError> {
        check_finite(Part::Numerator, num)?;
        check_finite(Part::Denominator, den)?;
        check_range(Part::Numerator, num)?;
        check_range(Part::Denominator, den)?;
        if den.len() > MAX_DEGREE + 1 {
            return Err(TfError::TooHigh {
                degree: den.len() - 1,
            });
        }
        if num.is_empty() {
            return Err(TfError::Empty {
                part: Part::Numerator,
            });
        }
        if den.is_empty() {
            return Err(TfError::Empty {
                part: Part::Denominator,
            });
        }
        if den.iter().all(|&c| c == 0.0) {
            return Err(TfError::ZeroDenominator);
        }
        if den[0] == 0.0 {
            return Err(TfError::ZeroLeadingDenominator {
                written: den
                    .iter()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(" "),
            });
        }
        Self::from_polys(Poly::new(num.to_vec()), Poly::new(den.to_vec()))
    }

    /// Parses coefficient lists separated by spaces and/or commas
    /// (`"-0.043 5.16, -1860.11"`).
    pub fn parse(num: &str, den: &str) -> Result<Self, TfError> {
        let n = parse_coeffs(Part::Numerator, num)?;
        let d = parse_coeffs(Part::Denominator, den)?;
        Self::new(&n, &d)
    }

    /// Builds from polynomials (already trimmed); checks properness and a
    /// non-zero denominator.
    pub fn from_polys(num: Poly, den: Poly) -> Result<Self, TfError> {
        if den.is_zero() {
            return Err(TfError::ZeroDenominator);
        }
        if let Some((index, &value)) = num
            .coeffs()
            .iter()
            .chain(den.coeffs())
            .enumerate()
            .find(|(_, c)| !c.is_finite())
        {
            return Err(TfError::NonFinite {
                part: if index < num.coeffs().len() {
                    Part::Numerator
                } else {
                    Part::Denominator
                },
                index: index + 1,
                value,
            });
        }
        if !num.is_zero() && num.degree() > den.degree() {
            return Err(TfError::Improper {
                num_degree: num.degree(),
                den_degree: den.degree(),
            });
        }
        let lead = den.leading();
        Ok(TransferFunction {
            num: num.scale(1.0 / lead),
            den: den.scale(1.0 / lead),
            given_num: num,
            given_den: den,
        })
    }

    /// The numerator, scaled so that the denominator is monic.
    pub fn num(&self) -> &Poly {
        &self.num
    }

    /// The monic denominator.
    pub fn den(&self) -> &Poly {
        &self.den
    }

    /// The numerator as given.
    pub fn given_num(&self) -> &Poly {
        &self.given_num
    }

    /// The denominator as given.
    pub fn given_den(&self) -> &Poly {
        &self.given_den
    }

    /// Order of the plant (degree of `D`).
    pub fn order(&self) -> usize {
        self.den.degree()
    }

    /// `P(s)`; infinite or NaN at a pole.
    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.given_num.eval_complex(s) / self.given_den.eval_complex(s)
    }

    /// `P(0)`, or `None` when `P` has a pole at the origin.
    pub fn dc_gain(&self) -> Option<f64> {
        let d0 = self.given_den.constant_term();
        (d0 != 0.0).then(|| self.given_num.constant_term() / d0)
    }

    /// Poles: roots of `D`, sorted by real part.
    pub fn poles(&self) -> Vec<Complex64> {
        self.den.roots()
    }

    /// Zeros: roots of `N` (none for the zero transfer function).
    pub fn zeros(&self) -> Vec<Complex64> {
        if self.num.is_zero() {
            Vec::new()
        } else {
            self.num.roots()
        }
    }

    /// `deg D − deg N` (the order for `P ≡ 0`).
    pub fn relative_degree(&self) -> usize {
        if self.num.is_zero() {
            self.den.degree()
        } else {
            self.den.degree() - self.num.degree()
        }
    }

    /// `P(∞) = 0`.
    pub fn is_strictly_proper(&self) -> bool {
        self.relative_degree() > 0
    }

    /// `P(∞)`: the direct feed-through.
    pub fn direct_term(&self) -> f64 {
        if self.num.is_zero() || self.num.degree() < self.den.degree() {
            0.0
        } else {
            self.num.leading()
        }
    }

    /// Every pole strictly in the open left half-plane (a pole within a
    /// relative `1e-10` of the imaginary axis counts as on it).
    pub fn is_stable(&self) -> bool {
        self.poles().iter().all(|&p| is_open_lhp(p))
    }
}

/// Whether `z` is in the open left half-plane with a relative margin that
/// rejects numerically-on-axis roots (an exact `0` is never stable).
pub fn is_open_lhp(z: Complex64) -> bool {
    z.re < -1e-10 * z.norm()
}

impl fmt::Display for TransferFunction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "({}) / ({})",
            PolyInS(&self.given_num),
            PolyInS(&self.given_den)
        )
    }
}

/// Displays a polynomial in `s`: `-0.043 s^3 + 5.16 s^2 - 1860.11 s + 54489.05`.
#[derive(Debug)]
pub struct PolyInS<'a>(pub &'a Poly);

impl fmt::Display for PolyInS<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = self.0.coeffs();
        let n = self.0.degree();
        let mut first = true;
        for (i, &a) in c.iter().enumerate() {
            let k = n - i;
            if a == 0.0 && !(first && k == 0) {
                continue;
            }
            // Coefficients the user typed print as typed; computed ones
            // (the -int models) are rounded to 7 significant digits.
            let mag = a.abs();
            let mag = if mag.to_string().len() > 10 {
                format!("{mag:.6e}").parse().unwrap_or(mag)
            } else {
                mag
            };
            if first {
                if a < 0.0 {
                    f.write_str("-")?;
                }
            } else {
                f.write_str(if a < 0.0 { " - " } else { " + " })?;
            }
            first = false;
            let power = match k {
                0 => String::new(),
                1 => "s".to_string(),
                _ => format!("s^{k}"),
            };
            if k > 0 && mag == 1.0 {
                f.write_str(&power)?;
            } else if k > 0 {
                write!(f, "{mag} {power}")?;
            } else {
                write!(f, "{mag}")?;
            }
        }
        Ok(())
    }
}

/// Highest denominator degree a transfer function may have: the paper's
/// plants are of degree 4, and root finding past ~30 (Wilkinson) gives
/// poles that are noise, at a cost that grows as the cube of the degree.
pub const MAX_DEGREE: usize = 30;

/// Non-zero coefficients within `[1e-150, 1e150]`: the analysis squares and
/// multiplies them (`1e308` overflowed to infinity and called a stable
/// plant unstable).
fn check_range(part: Part, c: &[f64]) -> Result<(), TfError> {
    match c
        .iter()
        .enumerate()
        .find(|(_, v)| **v != 0.0 && !(1e-150..=1e150).contains(&v.abs()))
    {
        Some((i, &value)) => Err(TfError::OutOfRange {
            part,
            index: i + 1,
            value,
        }),
        None => Ok(()),
    }
}

fn check_finite(part: Part, c: &[f64]) -> Result<(), TfError> {
    match c.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((i, &value)) => Err(TfError::NonFinite {
            part,
            index: i + 1,
            value,
        }),
        None => Ok(()),
    }
}

fn parse_coeffs(part: Part, text: &str) -> Result<Vec<f64>, TfError> {
    let tokens: Vec<&str> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .collect();
    if tokens.is_empty() {
        return Err(TfError::Empty { part });
    }
    tokens
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let value: f64 = t.parse().map_err(|_| TfError::NotANumber {
                part,
                index: i + 1,
                token: (*t).to_string(),
            })?;
            if value.is_finite() {
                Ok(value)
            } else {
                Err(TfError::NonFinite {
                    part,
                    index: i + 1,
                    value,
                })
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_signs_commas_and_spaces() {
        let p = TransferFunction::parse(
            "-0.043 5.16 -1860.11 54489.05",
            "1,86.155, 54490.53 ,29510.63 1481.6",
        )
        .unwrap();
        assert_eq!(p.given_num().coeffs(), &[-0.043, 5.16, -1860.11, 54489.05]);
        assert_eq!(p.den().coeffs()[0], 1.0);
        assert_eq!(p.relative_degree(), 1);
        assert!((p.dc_gain().unwrap() - 54489.05 / 1481.6).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_part_and_the_value() {
        let e = TransferFunction::parse("1 x", "1 2").unwrap_err();
        assert_eq!(e.part(), Part::Numerator);
        assert!(e.to_string().contains("'x'"), "{e}");
        let e = TransferFunction::parse("1", "1 inf").unwrap_err();
        assert!(matches!(
            e,
            TfError::NonFinite {
                part: Part::Denominator,
                index: 2,
                ..
            }
        ));
        let e = TransferFunction::parse("1", "NaN").unwrap_err();
        assert!(e.to_string().starts_with("denominator"), "{e}");
        assert!(matches!(
            TransferFunction::parse("", "1"),
            Err(TfError::Empty {
                part: Part::Numerator
            })
        ));
        assert!(matches!(
            TransferFunction::parse("1", " , "),
            Err(TfError::Empty {
                part: Part::Denominator
            })
        ));
        assert!(matches!(
            TransferFunction::parse("1", "0 0"),
            Err(TfError::ZeroDenominator)
        ));
        assert!(matches!(
            TransferFunction::parse("1", "0 1 2"),
            Err(TfError::ZeroLeadingDenominator { .. })
        ));
        assert!(matches!(
            TransferFunction::parse("1 2 3", "1 2"),
            Err(TfError::Improper {
                num_degree: 2,
                den_degree: 1
            })
        ));
        assert!(TransferFunction::parse("1e400", "1").is_err());
    }

    #[test]
    fn zero_inside_denominator_and_numerator_leading_zeros_are_fine() {
        let p = TransferFunction::parse("0 1 2", "1 0 2").unwrap();
        assert_eq!(p.num().coeffs(), &[1.0, 2.0]);
        assert!(!p.is_stable()); // s^2 + 2: poles on the axis
        let z = TransferFunction::parse("0", "1 1").unwrap();
        assert!(z.zeros().is_empty());
        assert_eq!(z.dc_gain(), Some(0.0));
    }

    #[test]
    fn normalisation_and_queries() {
        let p = TransferFunction::parse("1", "0.1 1 0").unwrap();
        assert_eq!(p.den().coeffs(), &[1.0, 10.0, 0.0]);
        assert_eq!(p.num().coeffs(), &[10.0]);
        assert_eq!(p.dc_gain(), None);
        let poles = p.poles();
        assert_eq!(poles[1], Complex64::new(0.0, 0.0));
        assert!((poles[0].re + 10.0).abs() < 1e-14);
        let v = p.eval(Complex64::new(0.0, 1.0));
        let want = Complex64::new(1.0, 0.0) / (Complex64::new(0.0, 1.0) * Complex64::new(1.0, 0.1));
        assert!((v - want).norm() < 1e-14);
        let biproper = TransferFunction::parse("2 1", "1 3").unwrap();
        assert!(!biproper.is_strictly_proper());
        assert_eq!(biproper.direct_term(), 2.0);
        assert_eq!(
            format!(
                "{}",
                TransferFunction::parse("-0.043 5.16 0 -1", "1 -1").unwrap_err()
            ),
            "improper transfer function: numerator degree 3 exceeds denominator degree 1 (a physical plant has deg N <= deg D)"
        );
        assert_eq!(
            TransferFunction::parse("-1 0 2", "1 -2 0 1")
                .unwrap()
                .to_string(),
            "(-s^2 + 2) / (s^3 - 2 s^2 + 1)"
        );
    }

    #[test]
    fn ill_posed_plants_are_refused_with_a_reason() {
        // 1e308 squared is infinity: a stable plant was called unstable.
        let e = TransferFunction::parse("1e308", "1 1e308 1e308").unwrap_err();
        assert!(matches!(e, TfError::OutOfRange { index: 1, .. }), "{e}");
        assert_eq!(e.part(), Part::Numerator);
        // Degree 1500 hung `check` (and ignored Ctrl-C); degree 60 gave noise.
        let long = vec!["1"; 1501].join(" ");
        let e = TransferFunction::parse("1", &long).unwrap_err();
        assert_eq!(e, TfError::TooHigh { degree: 1500 });
        assert!(e.to_string().contains("above 30"), "{e}");
        let ok = vec!["1"; MAX_DEGREE + 1].join(" ");
        assert!(TransferFunction::parse("1", &ok).is_ok());
    }
}
