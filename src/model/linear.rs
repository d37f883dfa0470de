//! Linearization at hover (docs/model.md §3) and exact zero-order-hold discretization.

use nalgebra::SMatrix;

use super::{ModelError, Params, NU, NX, NY, OUTPUT_STATE_INDEX};

/// Which coefficients the linear model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[non_exhaustive]
pub enum Coefficients {
    /// Derived from the nonlinear model (docs/model.md §3 formulas). The default.
    #[default]
    Derived,
    /// The paper's printed coefficients (eq. 15–20), kept for comparison only.
    Paper,
}

super::names!(Coefficients { Derived => "derived", Paper => "paper" });

/// A linear state-space model `x' = A x + B u`, `y = C x` in deviation coordinates around
/// hover; continuous (`ts == None`) or discrete with sampling time `ts`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel {
    /// State matrix (16×16).
    pub a: SMatrix<f64, NX, NX>,
    /// Input matrix (16×4).
    pub b: SMatrix<f64, NX, NU>,
    /// Output matrix (8×16), picking the generalized coordinates.
    pub c: SMatrix<f64, NY, NX>,
    /// Sampling time (s) for a discrete model; `None` for continuous.
    pub ts: Option<f64>,
}

/// The four distinct swing-coupling coefficients of docs/model.md §3, `(a(2,9), a(2,13), a(14,9),
/// a(14,13))`, for a given payload inertia.
fn swing_coefficients(p: &Params, ip: f64) -> (f64, f64, f64, f64) {
    let (big_m, m, l, g) = (p.quad_mass, p.payload_mass, p.cable_length, p.gravity);
    let mm = big_m + m;
    let d = big_m * m * l * l + mm * ip;
    let swing_inertia = m * l * l + ip;
    let a_2_9 = mm * g * swing_inertia / d;
    let a_2_13 = m * m * l * l * g / d;
    let a_14_9 = -m * l * a_2_9 / swing_inertia;
    let a_14_13 = -m * l * (a_2_13 + g) / swing_inertia;
    (a_2_9, a_2_13, a_14_9, a_14_13)
}

/// Continuous linear model at hover (any position, everything else zero,
/// `u_eq = [(M+m) g, 0, 0, 0]`), in deviation coordinates; `ts` is `None`.
///
/// - [`Coefficients::Derived`]: the exact Jacobian of [`derivative`](super::derivative) at
///   hover, in the closed form of the docs/model.md §3 table.
/// - [`Coefficients::Paper`]: a reconstruction of the paper's printed model, not its printed
///   digits: the same formulas with the payload inertia dropped (`Ip → 0`, so e.g.
///   `a(2,9) = (M+m) g / M`), and `a(16,11)` with the paper's sign, equal to `a(14,9)` instead
///   of `−a(14,9)`. The sign is wrong (a roll that pushes the quadrotor towards −y swings the
///   payload towards +y); with the paper's parameters every other coefficient is within 0.6 % of
///   `Derived`. For comparisons only.
///
/// # Errors
///
/// [`ModelError::InvalidParameter`] if `p` does not validate.
pub fn linearize(p: &Params, coeffs: Coefficients) -> Result<LinearModel, ModelError> {
    p.validate()?;
    let (a_2_9, a_2_13, a_14_9, a_14_13, a_16_11) = match coeffs {
        Coefficients::Derived => {
            let (a29, a213, a149, a1413) = swing_coefficients(p, p.ip);
            (a29, a213, a149, a1413, -a149)
        }
        Coefficients::Paper => {
            let (a29, a213, a149, a1413) = swing_coefficients(p, 0.0);
            (a29, a213, a149, a1413, a149)
        }
    };

    let mut a = SMatrix::<f64, NX, NX>::zeros();
    // 1-based (row, column) as printed in docs/model.md and the paper, so the table can be read
    // against the code.
    let mut set = |row: usize, col: usize, v: f64| a[(row - 1, col - 1)] = v;
    for k in 0..NX / 2 {
        set(2 * k + 1, 2 * k + 2, 1.0);
    }
    set(2, 9, a_2_9);
    set(4, 11, -a_2_9);
    set(2, 13, a_2_13);
    set(4, 15, a_2_13);
    set(14, 9, a_14_9);
    set(16, 11, a_16_11);
    set(14, 13, a_14_13);
    set(16, 15, a_14_13);

    let mut b = SMatrix::<f64, NX, NU>::zeros();
    b[(5, 0)] = 1.0 / p.total_mass();
    b[(7, 1)] = 1.0 / p.iz;
    b[(9, 2)] = 1.0 / p.iy;
    b[(11, 3)] = 1.0 / p.ix;

    let mut c = SMatrix::<f64, NY, NX>::zeros();
    for (i, &j) in OUTPUT_STATE_INDEX.iter().enumerate() {
        c[(i, j)] = 1.0;
    }
    Ok(LinearModel { a, b, c, ts: None })
}

/// Size of the augmented matrix `[[A, B], [0, 0]]`.
const NZ: usize = NX + NU;

/// Largest accepted 1-norm of `[A B]·ts`. The Padé scaling-and-squaring exponential forms
/// powers up to the 10th of the unscaled matrix to choose its scaling; above this they could
/// overflow and the squaring count would become unbounded. Physical models are near 10.
pub const MAX_DISCRETIZATION_NORM: f64 = 1e15;

/// Exact zero-order-hold discretization at sampling time `ts`:
/// `exp([[A, B], [0, 0]]·ts) = [[A_d, B_d], [0, I]]`, computed with nalgebra's
/// scaling-and-squaring Padé matrix exponential. `C` is unchanged; the result has
/// `ts == Some(ts)`.
///
/// # Errors
///
/// [`ModelError::AlreadyDiscrete`] if `lin` is already discrete,
/// [`ModelError::InvalidSamplingTime`] for a non-finite or non-positive `ts`,
/// [`ModelError::NonFinite`] (`what` = `"A"`, `"B"`, or `"A_d"`/`"B_d"` on overflow) for
/// non-finite matrices, and [`ModelError::NormTooLarge`] beyond `MAX_DISCRETIZATION_NORM` (1e15).
pub fn discretize_zoh(lin: &LinearModel, ts: f64) -> Result<LinearModel, ModelError> {
    if let Some(existing) = lin.ts {
        return Err(ModelError::AlreadyDiscrete { ts: existing });
    }
    if !(ts.is_finite() && ts > 0.0) {
        return Err(ModelError::InvalidSamplingTime(ts));
    }
    check_finite("A", lin.a.as_slice())?;
    check_finite("B", lin.b.as_slice())?;

    let mut z = SMatrix::<f64, NZ, NZ>::zeros();
    z.fixed_view_mut::<NX, NX>(0, 0).copy_from(&(lin.a * ts));
    z.fixed_view_mut::<NX, NU>(0, NX).copy_from(&(lin.b * ts));
    let norm = z.column_iter().map(|col| col.lp_norm(1)).fold(0.0, f64::max);
    // Entries are finite, so the norm is never NaN (it may be +inf, which is refused).
    if norm > MAX_DISCRETIZATION_NORM {
        return Err(ModelError::NormTooLarge { norm, limit: MAX_DISCRETIZATION_NORM });
    }

    let e = z.exp();
    let a = e.fixed_view::<NX, NX>(0, 0).into_owned();
    let b = e.fixed_view::<NX, NU>(0, NX).into_owned();
    check_finite("A_d", a.as_slice())?;
    check_finite("B_d", b.as_slice())?;
    Ok(LinearModel { a, b, c: lin.c, ts: Some(ts) })
}

fn check_finite(what: &'static str, v: &[f64]) -> Result<(), ModelError> {
    match v.iter().position(|e| !e.is_finite()) {
        Some(index) => Err(ModelError::NonFinite { what, index, value: v[index] }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{derivative, Input, State};

    /// 1-based access, matching the paper's numbering.
    fn at<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>, row: usize, col: usize) -> f64 {
        m[(row - 1, col - 1)]
    }

    fn derived() -> LinearModel {
        linearize(&Params::default(), Coefficients::Derived).unwrap()
    }

    #[test]
    fn derived_matches_the_table_of_model_md() {
        let lin = derived();
        let (a, b) = (&lin.a, &lin.b);
        let close = |got: f64, want: f64, what: &str| {
            assert!((got - want).abs() < 1e-6, "{what}: got {got}, table {want}");
        };
        close(at(a, 2, 9), 10.534785, "a(2,9)");
        close(at(a, 4, 11), -10.534785, "a(4,11)");
        close(at(a, 2, 13), 0.734785, "a(2,13)");
        close(at(a, 4, 15), 0.734785, "a(4,15)");
        close(at(a, 14, 9), -30.091198, "a(14,9)");
        close(at(a, 16, 11), 30.091198, "a(16,11)");
        close(at(a, 14, 13), -30.091198, "a(14,13)");
        close(at(a, 16, 15), -30.091198, "a(16,15)");
        close(at(b, 6, 1), 2.325581, "b(6,1)");
        close(at(b, 8, 2), 282.485876, "b(8,2)");
        close(at(b, 10, 3), 564.971751, "b(10,3)");
        close(at(b, 12, 4), 564.971751, "b(12,4)");
        for k in 0..8 {
            assert_eq!(at(a, 2 * k + 1, 2 * k + 2), 1.0, "integrator {k}");
        }
        let nonzero_a = a.iter().filter(|v| **v != 0.0).count();
        let nonzero_b = b.iter().filter(|v| **v != 0.0).count();
        assert_eq!((nonzero_a, nonzero_b), (16, 4));
        assert_eq!(lin.ts, None);
        for (i, &j) in OUTPUT_STATE_INDEX.iter().enumerate() {
            assert_eq!(lin.c.row(i).sum(), 1.0);
            assert_eq!(lin.c[(i, j)], 1.0);
        }
    }

    /// The analytic model must be the Jacobian of the nonlinear one, here for parameters where
    /// Ip matters and at a hover position away from the origin.
    #[test]
    fn derived_equals_central_difference_jacobian_of_derivative() {
        for p in [Params::default(), Params { ip: 2e-3, payload_mass: 0.2, ..Params::default() }] {
            let lin = linearize(&p, Coefficients::Derived).unwrap();
            let mut x0 = State::zeros();
            x0[0] = 1.5;
            x0[2] = -2.0;
            x0[4] = 3.0;
            let u0 = p.hover_input();
            let h = 1e-6;
            for j in 0..16 {
                let mut dx = State::zeros();
                dx[j] = h;
                let col = (derivative(&p, &(x0 + dx), &u0).unwrap()
                    - derivative(&p, &(x0 - dx), &u0).unwrap())
                    / (2.0 * h);
                for i in 0..16 {
                    let (fd, an) = (col[i], lin.a[(i, j)]);
                    assert!(
                        (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                        "A[{i},{j}]: fd {fd} vs {an}"
                    );
                }
            }
            for j in 0..4 {
                let mut du = Input::zeros();
                du[j] = h;
                let col = (derivative(&p, &x0, &(u0 + du)).unwrap()
                    - derivative(&p, &x0, &(u0 - du)).unwrap())
                    / (2.0 * h);
                for i in 0..16 {
                    let (fd, an) = (col[i], lin.b[(i, j)]);
                    assert!(
                        (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                        "B[{i},{j}]: fd {fd} vs {an}"
                    );
                }
            }
        }
    }

    fn reference_matrix(name: &str) -> Vec<Vec<f64>> {
        let json = crate::reference_data::paper_vectors();
        let rows = json[name]
            .as_array()
            .unwrap_or_else(|| panic!("tests/data/paper-vectors.json has no matrix `{name}`"));
        rows.iter()
            .map(|r| {
                r.as_array()
                    .unwrap_or_else(|| panic!("`{name}` row is not an array"))
                    .iter()
                    .map(|v| {
                        v.as_f64().unwrap_or_else(|| panic!("`{name}` entry {v} is not a number"))
                    })
                    .collect()
            })
            .collect()
    }

    /// Relative 1e-9, with an absolute floor of 1e-12 because the file prints 12 decimals.
    fn assert_matches_reference<const R: usize, const C: usize>(
        got: &SMatrix<f64, R, C>,
        name: &str,
    ) {
        let want = reference_matrix(name);
        assert_eq!((want.len(), want[0].len()), (R, C), "shape of `{name}`");
        for i in 0..R {
            assert_eq!(want[i].len(), C, "row {i} of `{name}`");
            for j in 0..C {
                let (g, w) = (got[(i, j)], want[i][j]);
                assert!(
                    (g - w).abs() <= 1e-9 * w.abs() + 1e-12,
                    "{name}[{i},{j}] (1-based ({},{})): got {g:.15}, reference {w:.15}",
                    i + 1,
                    j + 1
                );
            }
        }
    }

    #[test]
    fn continuous_model_matches_reference_vectors() {
        let lin = derived();
        assert_matches_reference(&lin.a, "A_c");
        assert_matches_reference(&lin.b, "B_c");
    }

    #[test]
    fn zoh_model_matches_reference_vectors() {
        let dis = discretize_zoh(&derived(), 0.1).unwrap();
        assert_eq!(dis.ts, Some(0.1));
        assert_eq!(dis.c, derived().c);
        assert_matches_reference(&dis.a, "A_d");
        assert_matches_reference(&dis.b, "B_d");
    }

    /// Holding u for 2·ts is the same as holding it for ts twice.
    #[test]
    fn zoh_composes_over_two_steps() {
        let lin = derived();
        let one = discretize_zoh(&lin, 0.05).unwrap();
        let two = discretize_zoh(&lin, 0.1).unwrap();
        assert!((one.a * one.a - two.a).amax() < 1e-12);
        assert!((one.a * one.b + one.b - two.b).amax() < 1e-12);
    }

    #[test]
    fn paper_coefficients_are_within_0_6_percent_except_the_a16_11_sign() {
        let d = derived();
        let p = linearize(&Params::default(), Coefficients::Paper).unwrap();
        assert_eq!(p.b, d.b);
        assert_eq!(p.c, d.c);
        for i in 0..16 {
            for j in 0..16 {
                let (pv, dv) = (p.a[(i, j)], d.a[(i, j)]);
                if (i, j) == (15, 10) {
                    assert!(pv < 0.0 && dv > 0.0, "a(16,11): paper {pv}, derived {dv}");
                    assert!(
                        (pv.abs() - dv).abs() < 0.006 * dv,
                        "|a(16,11)|: paper {pv}, derived {dv}"
                    );
                    assert_eq!(pv, at(&p.a, 14, 9));
                } else if dv == 0.0 {
                    assert_eq!(pv, 0.0, "a({},{}) must stay zero", i + 1, j + 1);
                } else {
                    let rel = (pv - dv).abs() / dv.abs();
                    assert!(
                        rel < 0.006,
                        "a({},{}): paper {pv}, derived {dv}, {rel:.2e}",
                        i + 1,
                        j + 1
                    );
                }
            }
        }
        // Ip dropped: a(2,9) = (M+m) g / M exactly.
        let q = Params::default();
        assert!((at(&p.a, 2, 9) - q.total_mass() * q.gravity / q.quad_mass).abs() < 1e-12);
        // And it is a different model.
        assert_ne!(p.a, d.a);
    }

    #[test]
    fn linearize_rejects_invalid_parameters() {
        let p = Params { iz: 0.0, ..Params::default() };
        assert!(matches!(
            linearize(&p, Coefficients::Derived),
            Err(ModelError::InvalidParameter { name: "iz", .. })
        ));
    }

    #[test]
    fn discretize_rejects_bad_sampling_times() {
        let lin = derived();
        for ts in [0.0, -0.1, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let r = discretize_zoh(&lin, ts);
            assert!(matches!(r, Err(ModelError::InvalidSamplingTime(_))), "ts {ts}: {r:?}");
        }
    }

    #[test]
    fn discretize_rejects_an_already_discrete_model() {
        let dis = discretize_zoh(&derived(), 0.1).unwrap();
        let err = discretize_zoh(&dis, 0.1).unwrap_err();
        assert_eq!(err, ModelError::AlreadyDiscrete { ts: 0.1 });
        assert!(err.to_string().contains("already discrete"), "{err}");
    }

    #[test]
    fn discretize_rejects_non_finite_and_huge_matrices() {
        let mut lin = derived();
        lin.b[(3, 2)] = f64::NAN;
        assert!(matches!(discretize_zoh(&lin, 0.1), Err(ModelError::NonFinite { what: "B", .. })));
        let mut lin = derived();
        lin.a[(0, 1)] = 1e300;
        assert!(matches!(discretize_zoh(&lin, 0.1), Err(ModelError::NormTooLarge { .. })));
    }
}
