//! Discrete algebraic Riccati equations by the structure-preserving doubling algorithm.

use nalgebra::DMatrix;

/// Solves `X = AᵀXA − AᵀXB (R + BᵀXB)⁻¹ BᵀXA + Q` for the stabilizing X.
///
/// Doubling converges quadratically (tens of iterations where the plain recursion needs
/// thousands on this model's slow swing modes), so a controller is built in milliseconds.
/// Returns `None` when it does not converge (the pair is not stabilizable/detectable).
pub fn dare(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let r_inv = r.clone().try_inverse()?;
    let mut ak = a.clone();
    let mut gk = b * r_inv * b.transpose();
    let mut hk = q.clone();
    for _ in 0..100 {
        let w = (&eye + &gk * &hk).try_inverse()?;
        let a_next = &ak * &w * &ak;
        let g_next = &gk + &ak * &w * &gk * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &w * &ak;
        let change = (&h_next - &hk).norm() / h_next.norm().max(1e-300);
        ak = a_next;
        gk = (&g_next + g_next.transpose()) * 0.5;
        hk = (&h_next + h_next.transpose()) * 0.5;
        if !change.is_finite() {
            return None;
        }
        if change < 1e-13 {
            return Some(hk);
        }
    }
    None
}

/// The LQR gain `K = (R + BᵀXB)⁻¹ BᵀXA` for `u = −K x`.
pub fn lqr_gain(a: &DMatrix<f64>, b: &DMatrix<f64>, q: &DMatrix<f64>, r: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let x = dare(a, b, q, r)?;
    let s = r + b.transpose() * &x * b;
    Some(s.try_inverse()? * b.transpose() * x * a)
}

/// The steady-state predicted covariance P of the Kalman filter of the model `(A, C)` with
/// process noise `Qn` and measurement noise `Rn`, for the update `x̂ = x̂⁻ + L (y − C x̂⁻)`
/// with the gain [`kalman_gain_of`] P.
pub fn kalman_covariance(a: &DMatrix<f64>, c: &DMatrix<f64>, qn: &DMatrix<f64>, rn: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    dare(&a.transpose(), &c.transpose(), qn, rn)
}

/// The Kalman gain `L = P Cᵀ (C P Cᵀ + Rn)⁻¹` of a predicted covariance P.
pub fn kalman_gain_of(c: &DMatrix<f64>, p: &DMatrix<f64>, rn: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let s = c * p * c.transpose() + rn;
    Some(p * c.transpose() * s.try_inverse()?)
}

/// How many gains from the start may sit at the steady state's before a start-up is taken to
/// have nothing to add ([`kalman_startup_gains`]).
const STARTUP_WAIT: usize = 4;

/// The start-up gains of a Kalman filter that is less sure of its state at its first update
/// than in the steady state: its predicted covariance then is `P + diag(extra)` (`p_ss` the
/// steady-state P of [`kalman_covariance`]), and the time-varying filter's gains
/// `L_k = P_k Cᵀ (C P_k Cᵀ + Rn)⁻¹`, `P_{k+1} = A (I − L_k C) P_k Aᵀ + Qn` follow, for up to
/// `max` updates. Returned: the gains until one is back within `tol` of the steady-state gain,
/// row by row relative to the row's largest entry, that one left out (none when the first
/// [`STARTUP_WAIT`] are all that close). `None` when an innovation covariance is singular.
pub fn kalman_startup_gains(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
    p_ss: &DMatrix<f64>,
    extra: &[f64],
    tol: f64,
    max: usize,
) -> Option<Vec<DMatrix<f64>>> {
    let steady = kalman_gain_of(c, p_ss, rn)?;
    let floor = 1e-9 * steady.amax().max(1e-300);
    let reach: Vec<f64> = steady.row_iter().map(|r| tol * r.amax().max(floor)).collect();
    let mut p = p_ss.clone();
    for (i, e) in extra.iter().enumerate() {
        p[(i, i)] += e;
    }
    let n = a.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let (mut gains, mut away) = (Vec::with_capacity(max), false);
    while gains.len() < max {
        let l = kalman_gain_of(c, &p, rn)?;
        // The first gains can sit at the steady state's (a covariance added on states that
        // are not measured reaches the gain only through the dynamics): the start-up ends at
        // the first gain back within reach after one that was not.
        let near = (0..n).all(|i| (l.row(i) - steady.row(i)).amax() <= reach[i]);
        if near && (away || gains.len() + 1 >= STARTUP_WAIT) {
            if !away {
                gains.clear();
            }
            break;
        }
        away |= !near;
        let next = a * ((&eye - &l * c) * &p) * a.transpose() + qn;
        p = (&next + next.transpose()) * 0.5;
        gains.push(l);
    }
    Some(gains)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The steady-state Kalman gain.
    fn kalman_gain(a: &DMatrix<f64>, c: &DMatrix<f64>, qn: &DMatrix<f64>, rn: &DMatrix<f64>) -> Option<DMatrix<f64>> {
        kalman_gain_of(c, &kalman_covariance(a, c, qn, rn)?, rn)
    }

    #[test]
    fn startup_gains_begin_faster_and_reach_the_steady_state() {
        // A position measured, a constant force on its velocity (the disturbance state of
        // an offset-free filter): unsure of the force at the start, the filter weighs the
        // first residuals more on it, then settles to the steady-state gain.
        let t = 0.1;
        let a = DMatrix::from_row_slice(3, 3, &[1.0, t, t * t / 2.0, 0.0, 1.0, t, 0.0, 0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        let qn = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1e-8, 1e-8, 1e-3]));
        let rn = DMatrix::from_element(1, 1, 1e-4);
        let steady = kalman_gain(&a, &c, &qn, &rn).unwrap();
        let p_ss = kalman_covariance(&a, &c, &qn, &rn).unwrap();
        let gains = kalman_startup_gains(&a, &c, &qn, &rn, &p_ss, &[0.0, 0.0, 1.0], 1e-2, 200).unwrap();
        assert!(gains.len() > 2 && gains.len() < 200, "{} start-up gains", gains.len());
        // The covariance on the force reaches its gain through the dynamics, so the first
        // gain is the steady state's and the next ones weigh the force more.
        assert!((gains[0][(2, 0)] - steady[(2, 0)]).abs() < 1e-9);
        let fastest = gains[1..4].iter().map(|l| l[(2, 0)]).fold(0.0, f64::max);
        assert!(fastest > 2.0 * steady[(2, 0)], "{fastest} vs {}", steady[(2, 0)]);
        // They end before the cap, nearer the steady state than where they started from.
        let off = |l: &DMatrix<f64>| (l - &steady).amax();
        assert!(off(gains.last().unwrap()) < off(&gains[2]) / 10.0);
        // Nothing added: nothing to start with.
        assert!(kalman_startup_gains(&a, &c, &qn, &rn, &p_ss, &[0.0; 3], 1e-2, 200).unwrap().is_empty());
    }

    #[test]
    fn dare_solution_satisfies_the_equation() {
        // A double integrator with an unstable mode: the residual must vanish.
        let a = DMatrix::from_row_slice(3, 3, &[1.0, 0.1, 0.0, 0.0, 1.0, 0.1, 0.0, 0.3, 1.05]);
        let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.0, 0.1]);
        let q = DMatrix::identity(3, 3);
        let r = DMatrix::from_element(1, 1, 1e-2);
        let x = dare(&a, &b, &q, &r).unwrap();
        let s = &r + b.transpose() * &x * &b;
        let rhs = a.transpose() * &x * &a - a.transpose() * &x * &b * s.try_inverse().unwrap() * b.transpose() * &x * &a + &q;
        assert!((&x - rhs).norm() < 1e-8 * x.norm(), "residual too large");
        // And the closed loop is stable.
        let k = lqr_gain(&a, &b, &q, &r).unwrap();
        let acl = &a - &b * k;
        let rho = acl.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max);
        assert!(rho < 1.0, "spectral radius {rho}");
    }

    #[test]
    fn kalman_gain_stabilizes_the_error_dynamics() {
        let a = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        let c = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
        let qn = DMatrix::identity(2, 2) * 1e-3;
        let rn = DMatrix::from_element(1, 1, 1e-2);
        let l = kalman_gain(&a, &c, &qn, &rn).unwrap();
        // Error of the filtered estimate evolves with (I − L C) A.
        let e = (DMatrix::identity(2, 2) - &l * &c) * &a;
        let rho = e.complex_eigenvalues().iter().map(|l| l.norm()).fold(0.0, f64::max);
        assert!(rho < 1.0, "spectral radius {rho}");
    }
}
