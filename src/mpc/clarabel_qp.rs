//! The one file that imports Clarabel: a condensed QP built once and updated in place each step.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;

/// Outcome of one Clarabel solve, in the controller's terms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClarabelOutcome {
    /// Solved to full or reduced accuracy: the iterate is a command.
    Solved,
    /// Primal infeasible (hard constraints cannot all hold).
    Infeasible,
    /// Iteration limit, numerical error, or no progress: the iterate is not a command.
    Failed,
}

/// A QP `min ½ zᵀPz + qᵀz  s.t.  G z ≤ b` whose P and G never change.
pub struct ClarabelQp {
    solver: DefaultSolver<f64>,
    m: usize,
    /// Variable scaling `z = D z'` that gives P a unit diagonal: the thrust and torque moves
    /// differ by five orders of magnitude in curvature, and without it the interior point
    /// stops with the thrust move off by ~1e-2 N while the torques are exact.
    d: Vec<f64>,
    q_scaled: Vec<f64>,
    b_buf: Vec<f64>,
}

impl std::fmt::Debug for ClarabelQp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClarabelQp").field("m", &self.m).finish_non_exhaustive()
    }
}

fn csc(dense: &DMatrix<f64>, upper_only: bool) -> CscMatrix<f64> {
    let (rows, cols) = dense.shape();
    let mut colptr = Vec::with_capacity(cols + 1);
    let mut rowval = Vec::new();
    let mut nzval = Vec::new();
    colptr.push(0);
    for j in 0..cols {
        let last = if upper_only { j + 1 } else { rows };
        for i in 0..last {
            let v = dense[(i, j)];
            if v != 0.0 {
                rowval.push(i);
                nzval.push(v);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

impl ClarabelQp {
    /// Sets the solver up once. `p` is the full symmetric Hessian, `g` the inequality rows; the
    /// first `q` and `b` are placeholders that every [`ClarabelQp::solve`] overwrites.
    pub fn new(p: &DMatrix<f64>, g: &DMatrix<f64>, max_iter: u32) -> Result<Self, String> {
        let n = p.nrows();
        let m = g.nrows();
        let d: Vec<f64> = (0..n).map(|i| 1.0 / p[(i, i)].max(1e-300).sqrt()).collect();
        let dm = DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(&d));
        let p = &dm * p * &dm;
        let g = g * &dm;
        // Presolve off and structural zeros kept, so that q and b can be updated in place;
        // iterative refinement off roughly halves the solve time at the same accuracy here.
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .iterative_refinement_enable(false)
            .tol_gap_abs(1e-9)
            .tol_gap_rel(1e-9)
            .max_iter(max_iter)
            .build()
            .map_err(|e| e.to_string())?;
        let cones: Vec<SupportedConeT<f64>> = vec![NonnegativeConeT(m)];
        let solver = DefaultSolver::new(&csc(&p, true), &vec![0.0; n], &csc(&g, false), &vec![1.0; m], &cones, settings)
            .map_err(|e| e.to_string())?;
        Ok(Self { solver, m, d, q_scaled: vec![0.0; n], b_buf: vec![0.0; m] })
    }

    /// Solves for this `q` and `b`; on success writes the minimiser into `z` and the
    /// constraint multipliers into `duals` (length m). Returns the outcome and the iterations;
    /// non-finite `q`, or NaN or −∞ in `b`, is `Failed` without touching the solver.
    pub fn solve(&mut self, q: &[f64], b: &[f64], z: &mut [f64], duals: &mut [f64]) -> (ClarabelOutcome, u32) {
        // Clarabel keeps its problem data between solves: NaN handed to it would stay there
        // and fail every later solve. Data that overflowed is a failure without asking it.
        if !q.iter().all(|v| v.is_finite()) || b.iter().any(|v| v.is_nan() || *v == f64::NEG_INFINITY) {
            return (ClarabelOutcome::Failed, 0);
        }
        for ((qs, qi), di) in self.q_scaled.iter_mut().zip(q).zip(&self.d) {
            *qs = qi * di;
        }
        self.b_buf.copy_from_slice(b);
        if self.solver.update_q(&self.q_scaled).is_err() || self.solver.update_b(&self.b_buf).is_err() {
            return (ClarabelOutcome::Failed, 0);
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        let outcome = match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => ClarabelOutcome::Solved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => ClarabelOutcome::Infeasible,
            _ => ClarabelOutcome::Failed,
        };
        if outcome == ClarabelOutcome::Solved {
            if sol.x.iter().any(|v| !v.is_finite()) {
                return (ClarabelOutcome::Failed, sol.iterations);
            }
            for ((zi, xi), di) in z.iter_mut().zip(&sol.x).zip(&self.d) {
                *zi = xi * di;
            }
            duals[..self.m].copy_from_slice(&sol.z);
        }
        (outcome, sol.iterations)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_data_fails_without_reaching_the_solver_and_later_solves_still_work() {
        // min ½z² + qz subject to z ≤ b (one variable, one row).
        let p = DMatrix::from_element(1, 1, 1.0);
        let g = DMatrix::from_element(1, 1, 1.0);
        let mut qp = ClarabelQp::new(&p, &g, 50).unwrap();
        let (mut z, mut duals) = (vec![0.0], vec![0.0]);
        for (q, b) in [(f64::NAN, 1.0), (f64::INFINITY, 1.0), (0.0, f64::NAN), (0.0, f64::NEG_INFINITY)] {
            let (outcome, iters) = qp.solve(&[q], &[b], &mut z, &mut duals);
            assert_eq!((outcome, iters), (ClarabelOutcome::Failed, 0), "q {q} b {b}");
            assert_eq!(z, [0.0], "z untouched");
        }
        // q = −2 wants z = 2; the bound z ≤ 1 holds it at 1.
        let (outcome, _) = qp.solve(&[-2.0], &[1.0], &mut z, &mut duals);
        assert_eq!(outcome, ClarabelOutcome::Solved);
        assert!((z[0] - 1.0).abs() < 1e-6, "z = {}", z[0]);
    }
}
