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
        // Presolve off and structural zeros kept, so that q and b can be updated in place;
        // iterative refinement off roughly halves the solve time at the same accuracy here.
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .iterative_refinement_enable(false)
            .max_iter(max_iter)
            .build()
            .map_err(|e| e.to_string())?;
        let cones: Vec<SupportedConeT<f64>> = vec![NonnegativeConeT(m)];
        let solver = DefaultSolver::new(&csc(p, true), &vec![0.0; n], &csc(g, false), &vec![1.0; m], &cones, settings)
            .map_err(|e| e.to_string())?;
        Ok(Self { solver, m })
    }

    /// Solves for this `q` and `b`; on success writes the minimiser into `z` and the
    /// constraint multipliers into `duals` (length m). Returns the outcome and the iterations.
    pub fn solve(&mut self, q: &[f64], b: &[f64], z: &mut [f64], duals: &mut [f64]) -> (ClarabelOutcome, u32) {
        if self.solver.update_q(&q.to_vec()).is_err() || self.solver.update_b(&b.to_vec()).is_err() {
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
            z.copy_from_slice(&sol.x);
            duals[..self.m].copy_from_slice(&sol.z);
        }
        (outcome, sol.iterations)
    }
}
