//! Augmented model and condensed prediction matrices (paper eq. 23–29).
//!
//! The model predicted from is the discrete linear model, optionally extended with the
//! actuator-lag states (`[x; a]`, 16 + 4): the augmented state is then `ζ = [x; a; u_{k−1}]`.

use nalgebra::{DMatrix, DVector};

use crate::model::{LinearModel, NU, NX};

/// Free and forced responses of one family of predicted quantities over the horizon:
/// `stacked = free · ζ + forced · ΔU + dist · d`.
#[derive(Debug, Clone)]
pub struct Stacked {
    /// Response to the augmented state ζ (rows = quantities × ny, columns = 20).
    pub free: DMatrix<f64>,
    /// Response to the moves ΔU (columns = 4 nu).
    pub forced: DMatrix<f64>,
    /// Response to constant disturbance inputs, when the model has them.
    pub dist: Option<DMatrix<f64>>,
}

/// The augmented model and the condensed matrices the controller needs.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Prediction horizon (steps).
    pub ny: usize,
    /// Control horizon (steps).
    pub nu: usize,
    /// Number of augmented states ζ (20, or 24 with the actuator-lag states).
    pub nz: usize,
    /// Predicted outputs (8 ny rows).
    pub y: Stacked,
    /// Predicted states (16 ny rows); built only when state constraints exist.
    pub x: Option<Stacked>,
    /// Condensed Hessian `H = Φᵀ Q̄ Φ + R̄` (4 nu square).
    pub h: DMatrix<f64>,
    /// Unconstrained gain `H⁻¹ Φᵀ Q̄`, so that `ΔU = K (R̂ − Ŷfree)` (eq. 29).
    pub k_unc: DMatrix<f64>,
    /// `Φᵀ Q̄`, the gradient map of the QP: `q = −Φᵀ Q̄ (R̂ − Ŷfree)`.
    pub phit_q: DMatrix<f64>,
}

/// Augmented matrices `Aa = [[A, B], [0, I]]`, `Ba = [[B], [I]]` of a discrete model
/// `x⁺ = A x + B u` with `nx = A.nrows()` states.
pub fn augmented(a: &DMatrix<f64>, b: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
    let nx = a.nrows();
    let nz = nx + NU;
    let mut aa = DMatrix::zeros(nz, nz);
    aa.view_mut((0, 0), (nx, nx)).copy_from(a);
    aa.view_mut((0, nx), (nx, NU)).copy_from(b);
    aa.view_mut((nx, nx), (NU, NU)).fill_with_identity();
    let mut ba = DMatrix::zeros(nz, NU);
    ba.view_mut((0, 0), (nx, NU)).copy_from(b);
    ba.view_mut((nx, 0), (NU, NU)).fill_with_identity();
    (aa, ba)
}

/// A discrete model as dynamic matrices `(A, B, C)`, possibly with more states than the
/// plant's 16 (the actuator-lag extension).
#[derive(Debug, Clone)]
pub struct ModelMatrices {
    /// State matrix (nx × nx).
    pub a: DMatrix<f64>,
    /// Input matrix (nx × 4).
    pub b: DMatrix<f64>,
    /// Output matrix (8 × nx).
    pub c: DMatrix<f64>,
}

impl ModelMatrices {
    /// The matrices of the 16-state discrete model.
    pub fn of(model: &LinearModel) -> Self {
        Self {
            a: DMatrix::from_iterator(NX, NX, model.a.iter().copied()),
            b: DMatrix::from_iterator(NX, NU, model.b.iter().copied()),
            c: DMatrix::from_iterator(model.c.nrows(), NX, model.c.iter().copied()),
        }
    }

    /// The model extended with a first-order lag per input, `ȧ = (u − a)/τ` (τ = 0: that input
    /// acts at once), discretized exactly with the model over `ts`: the state becomes `[x; a]`
    /// (20), and the plant is driven by `a` where it lags, by `u` where it does not. Built
    /// from the continuous model `ct`.
    pub fn with_lag(ct: &LinearModel, ts: f64, lag: &[f64; NU]) -> Self {
        let nx = NX + NU;
        let n = nx + NU;
        let mut m = DMatrix::zeros(n, n);
        m.view_mut((0, 0), (NX, NX)).copy_from(&ct.a);
        for i in 0..NU {
            if lag[i] > 0.0 {
                // x is driven by the actuator state a_i, which follows u_i.
                for r in 0..NX {
                    m[(r, NX + i)] = ct.b[(r, i)];
                }
                m[(NX + i, NX + i)] = -1.0 / lag[i];
                m[(NX + i, nx + i)] = 1.0 / lag[i];
            } else {
                for r in 0..NX {
                    m[(r, nx + i)] = ct.b[(r, i)];
                }
                // a_i copies u_i at once: it is not needed, and kept at zero.
            }
        }
        let e = (m * ts).exp();
        let a = e.view((0, 0), (nx, nx)).into_owned();
        let b = e.view((0, nx), (nx, NU)).into_owned();
        let mut c = DMatrix::zeros(ct.c.nrows(), nx);
        c.view_mut((0, 0), (ct.c.nrows(), NX)).copy_from(&ct.c);
        Self { a, b, c }
    }

    /// Number of states.
    pub fn nx(&self) -> usize {
        self.a.nrows()
    }
}

/// Stacks `sel · Aa^i` (i = 1..ny) and the move responses for a selection `sel` of ζ.
fn stack(
    aa: &DMatrix<f64>,
    ba: &DMatrix<f64>,
    bd: Option<&DMatrix<f64>>,
    sel: &DMatrix<f64>,
    ny: usize,
    nu: usize,
) -> Stacked {
    let p = sel.nrows();
    let nz = aa.nrows();
    let mut free = DMatrix::zeros(p * ny, nz);
    let mut forced = DMatrix::zeros(p * ny, NU * nu);
    let mut dist = bd.map(|b| DMatrix::zeros(p * ny, b.ncols()));
    // markov[l] = sel · Aa^l · Ba: the response l steps after a unit move.
    let mut power = sel.clone(); // sel · Aa^l
    let mut markov = Vec::with_capacity(ny);
    let mut dist_sum = bd.map(|b| DMatrix::zeros(p, b.ncols()));
    for i in 1..=ny {
        markov.push(&power * ba);
        if let (Some(b), Some(sum)) = (bd, dist_sum.as_mut()) {
            *sum += &power * b;
        }
        power = &power * aa;
        free.view_mut(((i - 1) * p, 0), (p, nz)).copy_from(&power);
        if let (Some(d), Some(sum)) = (dist.as_mut(), dist_sum.as_ref()) {
            d.view_mut(((i - 1) * p, 0), (p, sum.ncols())).copy_from(sum);
        }
    }
    for i in 1..=ny {
        for j in 0..nu.min(i) {
            forced.view_mut(((i - 1) * p, j * NU), (p, NU)).copy_from(&markov[i - 1 - j]);
        }
    }
    Stacked { free, forced, dist }
}

/// The condensed Hessian H = ΦᵀQ̄Φ + R̄ is not positive definite in floating point (the
/// horizon is too long for the sampling time and input weights).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct IllPosed {
    /// The failing Cholesky pivot, when known.
    pub pivot: Option<usize>,
}

impl Prediction {
    /// Builds the prediction matrices of a discrete model whose first 16 states are the
    /// plant's. `q` and `r` are the diagonal weights; `bd` (16 × nd) is the disturbance input
    /// matrix, if the estimator has one; `with_states` also stacks the predictions of the 16
    /// plant states (for state constraints). `Err` when the condensed Hessian is not
    /// numerically positive definite ([`IllPosed`]).
    pub fn from_matrices(
        model: &ModelMatrices,
        ny: usize,
        nu: usize,
        q: &[f64],
        r: &[f64],
        bd: Option<&DMatrix<f64>>,
        with_states: bool,
    ) -> Result<Self, IllPosed> {
        let (aa, ba) = augmented(&model.a, &model.b);
        let nz = aa.nrows();
        let bd_aug = bd.map(|b| {
            let mut m = DMatrix::zeros(nz, b.ncols());
            m.view_mut((0, 0), (NX, b.ncols())).copy_from(b);
            m
        });
        let mut sel_y = DMatrix::zeros(model.c.nrows(), nz);
        sel_y
            .view_mut((0, 0), (model.c.nrows(), model.nx()))
            .copy_from(&model.c);
        let y = stack(&aa, &ba, bd_aug.as_ref(), &sel_y, ny, nu);
        let x = with_states.then(|| {
            let mut sel_x = DMatrix::zeros(NX, nz);
            sel_x.view_mut((0, 0), (NX, NX)).fill_with_identity();
            stack(&aa, &ba, bd_aug.as_ref(), &sel_x, ny, nu)
        });
        let qbar = DVector::from_iterator(q.len() * ny, (0..ny).flat_map(|_| q.iter().copied()));
        let phit_q = {
            let mut m = y.forced.transpose();
            for (c, w) in qbar.iter().enumerate() {
                m.column_mut(c).scale_mut(*w);
            }
            m
        };
        let mut h = &phit_q * &y.forced;
        for j in 0..nu {
            for (c, w) in r.iter().enumerate() {
                h[(j * NU + c, j * NU + c)] += w;
            }
        }
        // H is SPD in exact arithmetic because R > 0 (validated). In floating point it is not
        // always: the prediction grows like ny⁴·ts⁴ through the chain of integrators, so with
        // a long horizon and a small R the Hessian's condition number passes 1/ε and Cholesky
        // breaks down. That is a property of the settings, reported as such.
        let Some(chol) = h.clone().cholesky() else {
            return Err(IllPosed { pivot: None });
        };
        // The active-set solver's criterion (a pivot below n·ε·max Hᵢᵢ has lost every digit),
        // so the constrained and unconstrained laws accept the same settings.
        let n = h.nrows();
        let threshold = n as f64 * f64::EPSILON * h.diagonal().max();
        if let Some(pivot) = (0..n).find(|&j| chol.l_dirty()[(j, j)].powi(2) <= threshold) {
            return Err(IllPosed { pivot: Some(pivot) });
        }
        let k_unc = chol.solve(&phit_q);
        Ok(Self {
            ny,
            nu,
            nz,
            y,
            x,
            h,
            k_unc,
            phit_q,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{discretize_zoh, linearize, Coefficients, Params};

    use crate::reference_data::paper_vectors as reference;

    fn paper_prediction() -> Prediction {
        let lin = linearize(&Params::default(), Coefficients::Derived).unwrap();
        let d = discretize_zoh(&lin, 0.1).unwrap();
        Prediction::from_matrices(&ModelMatrices::of(&d), 10, 3, &[1.0; 8], &[1e-5; 4], None, false).unwrap()
    }

    #[test]
    fn hessian_matches_the_reference() {
        let reference = reference();
        let p = paper_prediction();
        let h_ref = reference["H"].as_array().unwrap();
        assert_eq!(h_ref.len(), 12);
        for (i, row) in h_ref.iter().enumerate() {
            for (j, v) in row.as_array().unwrap().iter().enumerate() {
                let v = v.as_f64().unwrap();
                let got = p.h[(i, j)];
                assert!((got - v).abs() <= 1e-9 * v.abs().max(1.0), "H[{i}][{j}] = {got}, want {v}");
            }
        }
    }

    #[test]
    fn unconstrained_first_move_matches_the_reference() {
        let reference = reference();
        let p = paper_prediction();
        let case = &reference["unconstrained_first_move"];
        let zeta: Vec<f64> = case["zeta"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let r: Vec<f64> = case["reference"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let want: Vec<f64> = case["delta_U"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let zeta = DVector::from_vec(zeta);
        let free = &p.y.free * &zeta;
        let rhat = DVector::from_iterator(80, (0..10).flat_map(|_| r.iter().copied()));
        let du = &p.k_unc * (rhat - free);
        assert_eq!(want.len(), du.len());
        for (i, (g, w)) in du.iter().zip(&want).enumerate() {
            assert!((g - w).abs() <= 1e-8 * w.abs().max(1e-3), "ΔU[{i}] = {g}, want {w}");
        }
    }

    #[test]
    fn forced_response_is_causal_and_holds_after_nu() {
        let p = paper_prediction();
        // Output at step 1 cannot depend on the second move.
        assert!(p.y.forced.view((0, 4), (8, 8)).iter().all(|v| *v == 0.0));
        // A thrust move raises z at every step after it.
        for i in 0..10 {
            assert!(p.y.forced[(i * 8 + 2, 0)] > 0.0);
        }
    }
}
