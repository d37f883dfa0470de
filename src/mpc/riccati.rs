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

/// The steady-state Kalman gain `L = P Cᵀ (C P Cᵀ + Rn)⁻¹` (P the predicted covariance) for
/// the update `x̂ = x̂⁻ + L (y − C x̂⁻)`.
pub fn kalman_gain(a: &DMatrix<f64>, c: &DMatrix<f64>, qn: &DMatrix<f64>, rn: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let p = dare(&a.transpose(), &c.transpose(), qn, rn)?;
    let s = c * &p * c.transpose() + rn;
    Some(&p * c.transpose() * s.try_inverse()?)
}

#[cfg(test)]
mod tests {
    use super::*;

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
