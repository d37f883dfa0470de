//! Dense Goldfarb–Idnani dual active-set solver for small inequality-constrained QPs whose H and G are fixed.
//!
//! Problem: minimise ½ zᵀ H z + fᵀ z subject to G z ≤ b, H symmetric positive definite.
//!
//! The method (Goldfarb & Idnani 1983, with the numerics of quadprog/eiquadprog) is dual
//! feasible throughout: it starts at the unconstrained optimum z0 = −H⁻¹ f and adds violated
//! constraints one at a time, so the work is proportional to the number of constraints that
//! end up active, which in MPC is usually tiny compared with m. Every addition costs a scan of
//! all m rows for the most violated one, which is most of a solve's time; a solve warm-started
//! from a guessed active set ([`ActiveSetQp::solve_from`], the previous step's in online MPC)
//! makes the guessed constraints tight without scanning and then scans once to confirm. The active set is carried as a
//! QR-type factorisation L⁻¹ N = Q [R; 0] with J = L⁻ᵀ Q, updated by 2×2 reflections when a
//! constraint enters or leaves, so no step ever refactorises.
//!
//! Storage choices follow the inner loops: G (with unit-norm rows) is kept column-major so the
//! all-rows violation scan is a sequence of vectorisable axpys, and J is column-major because
//! every update rotates pairs of its columns.

use std::sync::Arc;

use nalgebra::DMatrix;

/// Guesses a warm start makes before it starts cold: each drops the constraints whose
/// multipliers came out negative in the one before.
const WARM_ROUNDS: usize = 3;

/// Absolute part of the violation threshold, in units of distance along the (unit) row normal.
const FEAS_TOL: f64 = 1e-9;
/// Relative part of the violation threshold, multiplying |bᵢ| / ‖gᵢ‖, so large offsets whose
/// rounding is larger than `FEAS_TOL` do not re-trigger constraints that are already satisfied.
const FEAS_REL_TOL: f64 = 1e-12;

/// Outcome of an active-set solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum AsStatus {
    /// The minimiser was found: every constraint holds to tolerance and every multiplier is ≥ 0.
    Solved,
    /// No z satisfies G z ≤ b (a violated constraint is a non-positive combination of the active
    /// ones), or the input was unusable (wrong lengths, NaN / −∞ in b, non-finite f) or the
    /// arithmetic overflowed. `z` then holds no minimiser.
    Infeasible,
    /// The iteration limit was hit first. `z` is the last iterate: it minimises the objective
    /// over the current active set but may violate other constraints.
    MaxIterations,
}

/// Errors building the solver (bad dimensions, H not positive definite, non-finite data).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AsError {
    /// H has no rows.
    #[error("H must have at least one row (n ≥ 1), got 0")]
    Empty,
    /// H is not square.
    #[error("H must be square: expected {rows}x{rows}, got {rows}x{cols}")]
    HessianNotSquare {
        /// Rows of H.
        rows: usize,
        /// Columns of H.
        cols: usize,
    },
    /// G does not have one column per decision variable.
    #[error("G must have n = {expected} columns (one per decision variable), got {got}")]
    ConstraintColumns {
        /// n, the size of H.
        expected: usize,
        /// Columns of G.
        got: usize,
    },
    /// An entry of H or G is NaN or infinite.
    #[error("{matrix} must be finite, got {value} at ({row}, {col})")]
    NonFinite {
        /// "H" or "G".
        matrix: &'static str,
        /// Row of the offending entry.
        row: usize,
        /// Column of the offending entry.
        col: usize,
        /// The entry itself.
        value: f64,
    },
    /// H differs from Hᵀ by more than rounding.
    #[error(
        "H must be symmetric: expected H[{row}][{col}] = H[{col}][{row}] within {tolerance:e}, \
         got {upper} vs {lower}"
    )]
    NotSymmetric {
        /// Row of the upper entry.
        row: usize,
        /// Column of the upper entry.
        col: usize,
        /// H[row][col].
        upper: f64,
        /// H[col][row].
        lower: f64,
        /// Allowed absolute difference.
        tolerance: f64,
    },
    /// The Cholesky factorisation of H broke down.
    #[error(
        "H must be positive definite: Cholesky pivot {pivot} expected > {threshold:e}, got {value:e}"
    )]
    NotPositiveDefinite {
        /// Index of the failing pivot.
        pivot: usize,
        /// The pivot value (Schur complement diagonal) that was too small.
        value: f64,
        /// The smallest acceptable pivot.
        threshold: f64,
    },
}

/// Result of [`ActiveSetQp::solve_from`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AsSolveInfo {
    /// How the solve ended.
    pub status: AsStatus,
    /// Constraint additions plus drops performed (0 when the unconstrained optimum is feasible).
    pub iterations: u32,
    /// ½ zᵀ H z + fᵀ z at the returned z; +∞ when the status is `Infeasible`.
    pub objective: f64,
    /// Scans of every row for the most violated one (one per constraint added by the dual
    /// method, plus the last, which finds none): most of a solve's time.
    pub scans: u32,
}

/// Goldfarb–Idnani solver for a fixed H and G; build once, call [`solve_from`](Self::solve_from)
/// per step.
///
/// All workspaces are allocated in [`new`](Self::new); a solve does not allocate.
#[derive(Debug, Clone)]
pub struct ActiveSetQp {
    n: usize,
    m: usize,
    /// The factorisation and scaled rows, shared by every clone: they depend only on H and G,
    /// so many controllers with the same settings hold one copy.
    f: Arc<Factors>,

    // Per-solve workspaces.
    /// J = L⁻ᵀ Q (column-major n×n); its first q columns span the active normals.
    jmat: Vec<f64>,
    /// Upper-triangular R (column-major n×n); only columns < q are meaningful.
    rmat: Vec<f64>,
    /// d = Jᵀ n⁺ for the constraint being added.
    d: Vec<f64>,
    /// Primal step direction J₂ d₂.
    step: Vec<f64>,
    /// Dual step direction R⁻¹ d₁.
    r: Vec<f64>,
    /// Multipliers of the active constraints (scaled-row units); slot q is the one being added.
    u: Vec<f64>,
    /// Active constraint indices in factorisation order.
    act: Vec<usize>,
    /// Number of active constraints.
    q: usize,
    is_active: Vec<bool>,
    x: Vec<f64>,
    /// The unconstrained optimum, kept while a warm start is tried (restored if it fails).
    x0: Vec<f64>,
    /// The warm start's current guess of the active set.
    guess: Vec<usize>,
    /// b scaled like the rows of G.
    bn: Vec<f64>,
    /// Per-row violation threshold (negative): a slack below it is a violation.
    thr: Vec<f64>,
    /// Slacks bn − Gn x.
    s: Vec<f64>,
    w: Vec<f64>,
    out_active: Vec<usize>,
    out_mult: Vec<f64>,
}

/// The parts of the solver that depend only on H and G.
#[derive(Debug)]
struct Factors {
    /// Cholesky factor L of H (lower, column-major), kept for the final objective value.
    l: Vec<f64>,
    /// J0 = L⁻ᵀ (upper triangular, column-major): the J of the empty active set.
    j0: Vec<f64>,
    /// G with every row scaled to unit length, column-major m×n (violation scan).
    g_cols: Vec<f64>,
    /// The same scaled G, row-major (gathering one constraint normal).
    g_rows: Vec<f64>,
    /// 1/‖gᵢ‖, or 0 for an all-zero row.
    inv_norm: Vec<f64>,
    /// Rows of G that are exactly zero: they only constrain b, never z.
    zero_rows: Vec<usize>,
    /// A constraint counts as linearly dependent on the active set when the part of its
    /// (H-metric) normal outside the active span is below this fraction of the whole.
    dep_tol: f64,
}

/// Dot product with four independent accumulators: floating-point adds are not reassociated by
/// the compiler, so a single running sum would serialise on the add latency.
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut acc = [0.0f64; 4];
    for (x, y) in ca.zip(cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[inline(always)]
fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// Applies the symmetric 2×2 reflection [c s; s −c] to a pair of equal-length vectors. A
/// reflection rather than a rotation because it zeroes the second entry with no sign fix-ups.
#[inline(always)]
fn reflect(c: f64, s: f64, a: &mut [f64], b: &mut [f64]) {
    for (ai, bi) in a.iter_mut().zip(b.iter_mut()) {
        let (t1, t2) = (*ai, *bi);
        *ai = c * t1 + s * t2;
        *bi = s * t1 - c * t2;
    }
}

/// Mutable views of columns `j` and `j + 1` of a column-major matrix with `n` rows.
#[inline(always)]
fn column_pair(mat: &mut [f64], n: usize, j: usize) -> (&mut [f64], &mut [f64]) {
    let (left, right) = mat[j * n..(j + 2) * n].split_at_mut(n);
    (left, right)
}

impl ActiveSetQp {
    /// Factors H and normalises G once; fails on bad shapes, non-finite data or an H that is not
    /// symmetric positive definite. G may have zero rows (m = 0).
    pub fn new(h: &DMatrix<f64>, g: &DMatrix<f64>) -> Result<Self, AsError> {
        let n = h.nrows();
        if h.ncols() != n {
            return Err(AsError::HessianNotSquare {
                rows: n,
                cols: h.ncols(),
            });
        }
        if n == 0 {
            return Err(AsError::Empty);
        }
        if g.ncols() != n {
            return Err(AsError::ConstraintColumns {
                expected: n,
                got: g.ncols(),
            });
        }
        let m = g.nrows();
        for (name, mat) in [("H", h), ("G", g)] {
            for c in 0..mat.ncols() {
                for r in 0..mat.nrows() {
                    let v = mat[(r, c)];
                    if !v.is_finite() {
                        return Err(AsError::NonFinite {
                            matrix: name,
                            row: r,
                            col: c,
                            value: v,
                        });
                    }
                }
            }
        }

        // Condensed MPC Hessians (BᵀQB + R) are symmetric only up to rounding, so accept a
        // relative mismatch and factor the symmetric part.
        let scale = h.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
        let sym_tol = 1e-9 * scale;
        for c in 0..n {
            for r in 0..c {
                let (upper, lower) = (h[(r, c)], h[(c, r)]);
                if (upper - lower).abs() > sym_tol {
                    return Err(AsError::NotSymmetric {
                        row: r,
                        col: c,
                        upper,
                        lower,
                        tolerance: sym_tol,
                    });
                }
            }
        }

        let mut l = vec![0.0; n * n];
        let max_diag = (0..n).fold(0.0f64, |acc, i| acc.max(h[(i, i)]));
        let threshold = (n as f64 * f64::EPSILON * max_diag).max(f64::MIN_POSITIVE);
        for j in 0..n {
            let mut djj = h[(j, j)];
            for k in 0..j {
                djj -= l[k * n + j] * l[k * n + j];
            }
            if djj.is_nan() || djj <= threshold {
                return Err(AsError::NotPositiveDefinite {
                    pivot: j,
                    value: djj,
                    threshold,
                });
            }
            let ljj = djj.sqrt();
            l[j * n + j] = ljj;
            for i in j + 1..n {
                let mut v = 0.5 * (h[(i, j)] + h[(j, i)]);
                for k in 0..j {
                    v -= l[k * n + i] * l[k * n + j];
                }
                l[j * n + i] = v / ljj;
            }
        }

        // Column c of L⁻¹ by forward substitution; it is row c of J0 = L⁻ᵀ.
        let mut j0 = vec![0.0; n * n];
        let mut y = vec![0.0; n];
        for c in 0..n {
            y.iter_mut().for_each(|v| *v = 0.0);
            y[c] = 1.0 / l[c * n + c];
            for k in c + 1..n {
                let mut acc = 0.0;
                for i in c..k {
                    acc += l[i * n + k] * y[i];
                }
                y[k] = -acc / l[k * n + k];
            }
            for k in c..n {
                j0[k * n + c] = y[k];
            }
        }

        let (mut dmin, mut dmax) = (f64::INFINITY, 0.0f64);
        for i in 0..n {
            dmin = dmin.min(l[i * n + i]);
            dmax = dmax.max(l[i * n + i]);
        }
        // diag(L) ratio is a cheap lower bound on cond(L); rounding in d = Jᵀ n⁺ grows with it.
        let dep_tol = (100.0 * n as f64 * f64::EPSILON * (dmax / dmin)).clamp(1e-10, 1e-6);

        let mut g_cols = vec![0.0; m * n];
        let mut g_rows = vec![0.0; m * n];
        let mut inv_norm = vec![0.0; m];
        let mut zero_rows = Vec::new();
        for i in 0..m {
            // Scale before squaring so rows with huge entries do not overflow to ∞.
            let amax = (0..n).fold(0.0f64, |acc, j| acc.max(g[(i, j)].abs()));
            if amax < f64::MIN_POSITIVE {
                zero_rows.push(i);
                continue;
            }
            let ss: f64 = (0..n).map(|j| (g[(i, j)] / amax).powi(2)).sum();
            let inv = 1.0 / (amax * ss.sqrt());
            inv_norm[i] = inv;
            for j in 0..n {
                let v = g[(i, j)] * inv;
                g_cols[j * m + i] = v;
                g_rows[i * n + j] = v;
            }
        }

        Ok(Self {
            n,
            m,
            f: Arc::new(Factors { l, j0, g_cols, g_rows, inv_norm, zero_rows, dep_tol }),
            jmat: vec![0.0; n * n],
            rmat: vec![0.0; n * n],
            d: vec![0.0; n],
            step: vec![0.0; n],
            r: vec![0.0; n],
            u: vec![0.0; n + 1],
            act: vec![0; n + 1],
            q: 0,
            is_active: vec![false; m],
            x: vec![0.0; n],
            x0: vec![0.0; n],
            guess: Vec::with_capacity(m),
            bn: vec![0.0; m],
            thr: vec![0.0; m],
            s: vec![0.0; m],
            w: vec![0.0; n],
            out_active: Vec::with_capacity(n + 1),
            out_mult: Vec::with_capacity(n + 1),
        })
    }

    /// Number of decision variables.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of constraint rows.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Indices of the constraints active at the last solution (in G's row order, ascending).
    pub fn active_set(&self) -> &[usize] {
        &self.out_active
    }

    /// Lagrange multipliers of the active constraints, same order as active_set().
    ///
    /// They refer to the constraints as given (unscaled rows), so H z + f + Gᵀ λ = 0.
    pub fn multipliers(&self) -> &[f64] {
        &self.out_mult
    }

    /// A cold solve: [`solve_from`](Self::solve_from) with no guess, from the unconstrained
    /// optimum.
    pub fn solve(&mut self, f: &[f64], b: &[f64], z: &mut [f64], max_iter: usize) -> AsSolveInfo {
        self.solve_from(f, b, z, max_iter, &[])
    }

    /// Solves for this f (len n) and b (len m); writes the minimiser into `z` (len n).
    ///
    /// Entries of b may be +∞ (absent bound). NaN or −∞ in b, non-finite f, or wrong slice
    /// lengths give `Infeasible` with `z` untouched. `max_iter` bounds additions plus drops.
    ///
    /// The solve starts from a guess of the active set, `warm` (empty: the unconstrained
    /// optimum, a cold start), typically the previous step's [`active_set`](Self::active_set)
    /// in online MPC, where the active set rarely changes between steps.
    ///
    /// The guessed constraints are made tight first, each by one factorisation update and no
    /// scan of the other rows. When their multipliers come out ≥ 0, that is a dual-feasible
    /// start, and the method goes on from it as from any of its own iterates: one scan
    /// confirms that nothing else is violated, or adds what is. A negative multiplier marks a
    /// constraint that has left the active set: the guess is made again without those (at most
    /// [`WARM_ROUNDS`] guesses), and if none is dual feasible the solve starts cold. The
    /// minimiser is the same either way (the QP is strictly convex); the path, and so the last
    /// bits of rounding, differ. Indices out of range, repeated, dependent on the ones before or
    /// of absent bounds are passed over. The guessed updates count as iterations.
    ///
    /// On an x86-64 processor with AVX2 the same code runs compiled for AVX2 (chosen at run
    /// time, once per solve): its vector loops take four values at a time instead of two. The
    /// answer is the same to the bit either way: every loop does the same operations in the
    /// same order (the dot products' four accumulators are written out, and Rust never fuses a
    /// multiply and an add), only more of them at once. The in-process step measured 0.88× with
    /// the whole build at `x86-64-v3` (BENCHMARKS.md).
    pub fn solve_from(&mut self, f: &[f64], b: &[f64], z: &mut [f64], max_iter: usize, warm: &[usize]) -> AsSolveInfo {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor has AVX2, checked just above.
            return unsafe { self.solve_from_avx2(f, b, z, max_iter, warm) };
        }
        self.solve_from_here(f, b, z, max_iter, warm)
    }

    /// [`solve_from`](Self::solve_from) compiled for AVX2.
    ///
    /// # Safety
    ///
    /// The processor must have AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn solve_from_avx2(&mut self, f: &[f64], b: &[f64], z: &mut [f64], max_iter: usize, warm: &[usize]) -> AsSolveInfo {
        self.solve_from_here(f, b, z, max_iter, warm)
    }

    /// The solve itself, inlined into each of its entry points (as are the steps it calls), so
    /// that each is compiled for its entry's instruction set.
    #[inline(always)]
    fn solve_from_here(&mut self, f: &[f64], b: &[f64], z: &mut [f64], max_iter: usize, warm: &[usize]) -> AsSolveInfo {
        debug_assert_eq!(f.len(), self.n, "f has the wrong length");
        debug_assert_eq!(b.len(), self.m, "b has the wrong length");
        debug_assert_eq!(z.len(), self.n, "z has the wrong length");
        let (n, m) = (self.n, self.m);

        for &i in &self.act[..self.q] {
            self.is_active[i] = false;
        }
        self.q = 0;
        self.out_active.clear();
        self.out_mult.clear();

        let rejected = AsSolveInfo {
            status: AsStatus::Infeasible,
            iterations: 0,
            objective: f64::INFINITY,
            scans: 0,
        };
        if f.len() != n || b.len() != m || z.len() != n || !f.iter().all(|v| v.is_finite()) {
            return rejected;
        }
        let mut bad_b = false;
        for (((&bi, &inv), bn), thr) in b
            .iter()
            .zip(&self.f.inv_norm)
            .zip(&mut self.bn)
            .zip(&mut self.thr)
        {
            bad_b |= bi.is_nan() || bi == f64::NEG_INFINITY;
            let v = bi * inv;
            *bn = v;
            *thr = -(FEAS_TOL + FEAS_REL_TOL * v.abs());
        }
        if bad_b {
            return rejected;
        }
        for &i in &self.f.zero_rows {
            if b[i] < -FEAS_TOL {
                return rejected;
            }
            self.bn[i] = f64::INFINITY;
            self.thr[i] = f64::NEG_INFINITY;
        }

        // z0 = −J0 J0ᵀ f, and the unconstrained objective is −½‖J0ᵀ f‖².
        for j in 0..n {
            self.w[j] = dot(&self.f.j0[j * n..j * n + j + 1], &f[..=j]);
        }
        self.x.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..n {
            axpy(
                -self.w[j],
                &self.f.j0[j * n..j * n + j + 1],
                &mut self.x[..=j],
            );
        }
        let obj0 = -0.5 * dot(&self.w, &self.w);

        let mut iters = 0usize;
        let mut j_ready = false;
        if !warm.is_empty() && warm.len() < max_iter {
            self.x0.copy_from_slice(&self.x);
            let mut guess = std::mem::take(&mut self.guess);
            guess.clear();
            guess.extend_from_slice(warm);
            for _ in 0..WARM_ROUNDS {
                self.jmat.copy_from_slice(&self.f.j0);
                iters += self.make_tight(&guess);
                let scale = self.u[..self.q].iter().fold(1.0f64, |a, v| a.max(v.abs()));
                let tol = -1e-12 * scale;
                if self.u[..self.q].iter().all(|&u| u >= tol) {
                    j_ready = true;
                    break;
                }
                // A negative multiplier: that constraint has left the active set. Guess again
                // without the ones that came out negative, from z0.
                guess.clear();
                guess.extend((0..self.q).filter(|&k| self.u[k] >= tol).map(|k| self.act[k]));
                for &i in &self.act[..self.q] {
                    self.is_active[i] = false;
                }
                self.q = 0;
                self.x.copy_from_slice(&self.x0);
                if guess.is_empty() {
                    break;
                }
            }
            self.guess = guess;
            if !j_ready {
                // No dual-feasible guess: start from z0 as a cold solve does.
                for &i in &self.act[..self.q] {
                    self.is_active[i] = false;
                }
                self.q = 0;
                self.x.copy_from_slice(&self.x0);
            }
        }
        let mut scans = 0u32;
        let status = 'outer: loop {
            self.compute_slacks();
            scans += 1;
            let Some(p) = self.most_violated() else {
                break AsStatus::Solved;
            };
            if !j_ready {
                self.jmat.copy_from_slice(&self.f.j0);
                j_ready = true;
            }
            let mut sp = self.s[p];
            self.u[self.q] = 0.0;
            loop {
                if iters >= max_iter {
                    break 'outer AsStatus::MaxIterations;
                }
                iters += 1;
                let q = self.q;
                let (d1sq, d2sq) = self.directions(p);

                // Dual (partial) step: largest t keeping the active multipliers ≥ 0.
                let mut t1 = f64::INFINITY;
                let mut drop_pos = usize::MAX;
                for k in 0..q {
                    let rk = self.r[k];
                    if rk > 0.0 {
                        // Clamp so rounding in earlier updates cannot produce a backward step.
                        let ratio = self.u[k].max(0.0) / rk;
                        if ratio < t1 {
                            t1 = ratio;
                            drop_pos = k;
                        }
                    }
                }
                // Primal (full) step: n⁺ᵀ step = ‖d₂‖², so t2 closes the violation exactly.
                let independent = d2sq > self.f.dep_tol * self.f.dep_tol * (d1sq + d2sq);
                let t2 = if independent {
                    (-sp).max(0.0) / d2sq
                } else {
                    f64::INFINITY
                };
                let t = t1.min(t2);
                if t == f64::INFINITY || t.is_nan() {
                    // Dependent on the active set and no multiplier limits the dual ray: the
                    // violated constraint is a non-positive combination of active ones.
                    break 'outer AsStatus::Infeasible;
                }

                for k in 0..q {
                    self.u[k] -= t * self.r[k];
                }
                self.u[q] += t;
                if independent {
                    axpy(t, &self.step, &mut self.x);
                }
                if independent && t2 <= t1 {
                    self.add_constraint();
                    self.act[q] = p;
                    self.is_active[p] = true;
                    self.q = q + 1;
                    continue 'outer;
                }
                self.drop_constraint(drop_pos);
                if independent {
                    sp = self.bn[p] - dot(&self.f.g_rows[p * n..(p + 1) * n], &self.x);
                }
            }
        };

        z.copy_from_slice(&self.x);
        for k in 0..self.q {
            let i = self.act[k];
            self.out_active.push(i);
            self.out_mult.push(self.u[k] * self.f.inv_norm[i]);
        }
        // Insertion sort of (index, multiplier) pairs: q ≤ n is tiny and this cannot allocate.
        for k in 1..self.out_active.len() {
            let mut j = k;
            while j > 0 && self.out_active[j - 1] > self.out_active[j] {
                self.out_active.swap(j - 1, j);
                self.out_mult.swap(j - 1, j);
                j -= 1;
            }
        }

        let iterations = u32::try_from(iters).unwrap_or(u32::MAX);
        if status == AsStatus::Infeasible {
            return AsSolveInfo {
                status,
                iterations,
                objective: f64::INFINITY,
                scans,
            };
        }
        let objective = if iters == 0 {
            obj0
        } else {
            self.objective_at_x(f)
        };
        if !objective.is_finite() || !self.x.iter().all(|v| v.is_finite()) {
            // Overflow somewhere (absurdly scaled but finite input): no usable answer.
            return AsSolveInfo {
                status: AsStatus::Infeasible,
                iterations,
                objective: f64::INFINITY,
                scans,
            };
        }
        AsSolveInfo {
            status,
            iterations,
            objective,
            scans,
        }
    }

    /// Adds the constraints of `warm` to the active set, each made tight by a full step of
    /// either sign (a cold solve only ever steps towards a violated constraint), so that x is
    /// the minimiser with those constraints as equalities and u their multipliers, whatever
    /// their signs. Returns the number of constraints added.
    #[inline(always)]
    fn make_tight(&mut self, warm: &[usize]) -> usize {
        let n = self.n;
        let mut added = 0;
        for &p in warm {
            let q = self.q;
            if q == n {
                break;
            }
            if p >= self.m || self.is_active[p] || self.bn[p] == f64::INFINITY {
                continue;
            }
            let (d1sq, d2sq) = self.directions(p);
            if d2sq <= self.f.dep_tol * self.f.dep_tol * (d1sq + d2sq) {
                continue;
            }
            // n⁺ᵀ step = ‖d₂‖² with n⁺ = −gₚ: this t brings the slack bnₚ − gₚ·x to zero.
            let t = -(self.bn[p] - dot(&self.f.g_rows[p * n..(p + 1) * n], &self.x)) / d2sq;
            for k in 0..q {
                self.u[k] -= t * self.r[k];
            }
            self.u[q] = t;
            axpy(t, &self.step, &mut self.x);
            self.add_constraint();
            self.act[q] = p;
            self.is_active[p] = true;
            self.q = q + 1;
            added += 1;
        }
        added
    }

    /// What adding row `p` to the active set needs: d = Jᵀ n⁺ (the constraint in "≥" form has
    /// normal n⁺ = −gₚ), the primal direction J₂ d₂ into `step`, the dual direction R⁻¹ d₁ into
    /// `r`. Returns (‖d₁‖², ‖d₂‖²).
    #[inline(always)]
    fn directions(&mut self, p: usize) -> (f64, f64) {
        let (n, q) = (self.n, self.q);
        let gp = &self.f.g_rows[p * n..(p + 1) * n];
        for j in 0..n {
            self.d[j] = -dot(&self.jmat[j * n..(j + 1) * n], gp);
        }
        self.step.iter_mut().for_each(|v| *v = 0.0);
        for j in q..n {
            axpy(self.d[j], &self.jmat[j * n..(j + 1) * n], &mut self.step);
        }
        // r = R⁻¹ d₁, column-oriented so each update reads a contiguous column of R.
        self.r[..q].copy_from_slice(&self.d[..q]);
        for k in (0..q).rev() {
            let rk = self.r[k] / self.rmat[k * n + k];
            self.r[k] = rk;
            axpy(-rk, &self.rmat[k * n..k * n + k], &mut self.r[..k]);
        }
        (dot(&self.d[..q], &self.d[..q]), dot(&self.d[q..], &self.d[q..]))
    }

    /// ½‖Lᵀx‖² + fᵀx.
    #[inline(always)]
    fn objective_at_x(&self, f: &[f64]) -> f64 {
        let n = self.n;
        let mut quad = 0.0;
        for j in 0..n {
            let v = dot(&self.f.l[j * n + j..(j + 1) * n], &self.x[j..]);
            quad += v * v;
        }
        0.5 * quad + dot(f, &self.x)
    }

    /// s = bn − Gn x over all rows (column axpys: contiguous and vectorisable).
    ///
    /// This is most of a solve's time (it runs once per added constraint over every row), so
    /// the nonzero columns are applied four at a time: each `s[i]` is read and written once per
    /// four columns instead of once per column. Every `s[i]` still sees the same operations in
    /// the same order as one column at a time, so the result is bit-identical.
    #[inline(always)]
    fn compute_slacks(&mut self) {
        let m = self.m;
        self.s.copy_from_slice(&self.bn);
        let cols = &self.f.g_cols;
        let col = |j: usize| &cols[j * m..(j + 1) * m];
        let mut pending = [0usize; 4];
        let mut k = 0;
        for (j, &xj) in self.x.iter().enumerate() {
            if xj == 0.0 {
                continue;
            }
            pending[k] = j;
            k += 1;
            if k == 4 {
                let [a, b, c, d] = pending;
                let (xa, xb, xc, xd) = (self.x[a], self.x[b], self.x[c], self.x[d]);
                let (ga, gb, gc, gd) = (col(a), col(b), col(c), col(d));
                for ((((si, a), b), c), d) in self.s.iter_mut().zip(ga).zip(gb).zip(gc).zip(gd) {
                    *si = *si - a * xa - b * xb - c * xc - d * xd;
                }
                k = 0;
            }
        }
        for &j in &pending[..k] {
            let xj = self.x[j];
            for (si, gi) in self.s.iter_mut().zip(col(j)) {
                *si -= gi * xj;
            }
        }
    }

    /// The inactive row with the most negative slack below its threshold, if any.
    #[inline(always)]
    fn most_violated(&self) -> Option<usize> {
        let mut best = f64::INFINITY;
        let mut arg = None;
        for (i, (&si, &ti)) in self.s.iter().zip(&self.thr).enumerate() {
            if si < ti && si < best && !self.is_active[i] {
                best = si;
                arg = Some(i);
            }
        }
        arg
    }

    /// Reflects d₂ onto its first entry (updating J's trailing columns alike) and appends d₁ with
    /// that entry as the new last column of R.
    #[inline(always)]
    fn add_constraint(&mut self) {
        let (n, q) = (self.n, self.q);
        for j in (q + 1..n).rev() {
            let (a, bb) = (self.d[j - 1], self.d[j]);
            if bb == 0.0 {
                continue;
            }
            let h = (a * a + bb * bb).sqrt();
            let (c, s) = (a / h, bb / h);
            self.d[j - 1] = h;
            self.d[j] = 0.0;
            let (left, right) = column_pair(&mut self.jmat, n, j - 1);
            reflect(c, s, left, right);
        }
        self.rmat[q * n..q * n + q + 1].copy_from_slice(&self.d[..=q]);
    }

    /// Removes the active constraint at factorisation position `pos`, shifting the later ones
    /// (and the pending multiplier in slot q) down and restoring R's triangular shape.
    #[inline(always)]
    fn drop_constraint(&mut self, pos: usize) {
        let n = self.n;
        let q = self.q;
        debug_assert!(pos < q);
        self.is_active[self.act[pos]] = false;
        self.act.copy_within(pos + 1..q, pos);
        self.u.copy_within(pos + 1..=q, pos);
        self.rmat.copy_within((pos + 1) * n..q * n, pos * n);
        let q = q - 1;
        self.q = q;
        // Each shifted column k has one sub-diagonal entry, at row k + 1.
        for j in pos..q {
            let (a, bb) = (self.rmat[j * n + j], self.rmat[j * n + j + 1]);
            if bb == 0.0 {
                continue;
            }
            let h = (a * a + bb * bb).sqrt();
            let (c, s) = (a / h, bb / h);
            self.rmat[j * n + j] = h;
            self.rmat[j * n + j + 1] = 0.0;
            for k in j + 1..q {
                let (t1, t2) = (self.rmat[k * n + j], self.rmat[k * n + j + 1]);
                self.rmat[k * n + j] = c * t1 + s * t2;
                self.rmat[k * n + j + 1] = s * t1 - c * t2;
            }
            let (left, right) = column_pair(&mut self.jmat, n, j);
            reflect(c, s, left, right);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clarabel::algebra::*;
    use clarabel::solver::*;
    use nalgebra::DVector;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const MAX_ITER: usize = 1000;

    struct Reference {
        status: SolverStatus,
        x: Vec<f64>,
        obj: f64,
    }

    /// Clarabel with tight tolerances; G z + s = b, s ≥ 0 is exactly G z ≤ b.
    fn clarabel(h: &DMatrix<f64>, f: &[f64], g: &DMatrix<f64>, b: &[f64]) -> Reference {
        let n = h.nrows();
        let p_rows: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| if j >= i { h[(i, j)] } else { 0.0 })
                    .collect()
            })
            .collect();
        let a_rows: Vec<Vec<f64>> = (0..g.nrows())
            .map(|i| (0..n).map(|j| g[(i, j)]).collect())
            .collect();
        let p = CscMatrix::from(&p_rows);
        let a = CscMatrix::from(&a_rows);
        let cones = [NonnegativeConeT(g.nrows())];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(500)
            .tol_gap_abs(1e-11)
            .tol_gap_rel(1e-11)
            .tol_feas(1e-11)
            .build()
            .unwrap();
        let mut solver = DefaultSolver::new(&p, f, &a, b, &cones, settings).unwrap();
        solver.solve();
        let x = solver.solution.x.clone();
        Reference {
            status: solver.solution.status,
            obj: objective(h, f, &x),
            x,
        }
    }

    fn objective(h: &DMatrix<f64>, f: &[f64], z: &[f64]) -> f64 {
        let zv = DVector::from_column_slice(z);
        0.5 * zv.dot(&(h * &zv)) + zv.dot(&DVector::from_column_slice(f))
    }

    fn inf_norm(v: &[f64]) -> f64 {
        v.iter().fold(0.0f64, |a, x| a.max(x.abs()))
    }

    /// Checks the KKT conditions of the solver's last answer against the original data.
    fn assert_kkt(
        qp: &ActiveSetQp,
        h: &DMatrix<f64>,
        f: &[f64],
        g: &DMatrix<f64>,
        b: &[f64],
        z: &[f64],
    ) {
        let (n, m) = (h.nrows(), g.nrows());
        let act = qp.active_set();
        let mult = qp.multipliers();
        assert_eq!(act.len(), mult.len());
        assert!(
            act.windows(2).all(|w| w[0] < w[1]),
            "active set not ascending: {act:?}"
        );
        let mut lam = vec![0.0; m];
        for (&i, &l) in act.iter().zip(mult) {
            assert!(i < m);
            lam[i] = l;
        }
        let zv = DVector::from_column_slice(z);
        let hz = h * &zv;
        let grad =
            &hz + DVector::from_column_slice(f) + g.transpose() * DVector::from_vec(lam.clone());
        let scale = 1.0 + inf_norm(f) + inf_norm(hz.as_slice());
        let stat = inf_norm(grad.as_slice());
        assert!(
            stat <= 1e-8 * scale,
            "stationarity residual {stat:e} (scale {scale:e})"
        );
        let gz = g * &zv;
        let znorm = 1.0 + inf_norm(z);
        for i in 0..m {
            let row_norm = g.row(i).norm();
            let tol = 1e-8 * (1.0 + row_norm * znorm + b[i].abs().min(1e12));
            let viol = gz[i] - b[i];
            assert!(viol <= tol, "row {i} violated by {viol:e} (tol {tol:e})");
            assert!(lam[i] >= -1e-9, "row {i} has multiplier {}", lam[i]);
            // λ = 0 rows are complementary whatever the slack (which is −∞ for absent bounds).
            let comp = if lam[i] == 0.0 {
                0.0
            } else {
                (lam[i] * viol).abs()
            };
            assert!(
                comp <= 1e-8 * (1.0 + lam[i].abs()) * (1.0 + row_norm * znorm),
                "row {i}: complementarity {comp:e} (λ = {}, slack = {viol:e})",
                lam[i]
            );
        }
        assert_eq!(n, z.len());
    }

    fn assert_matches_reference(r: &Reference, info: &AsSolveInfo, z: &[f64], ctx: &str) {
        assert_eq!(
            r.status,
            SolverStatus::Solved,
            "{ctx}: reference did not solve"
        );
        assert_eq!(info.status, AsStatus::Solved, "{ctx}");
        let rel = (info.objective - r.obj).abs() / (1.0 + r.obj.abs());
        assert!(
            rel <= 1e-6,
            "{ctx}: objective {} vs clarabel {} (rel {rel:e})",
            info.objective,
            r.obj
        );
        let zscale = 1.0 + inf_norm(&r.x);
        let dz = z
            .iter()
            .zip(&r.x)
            .fold(0.0f64, |a, (x, y)| a.max((x - y).abs()));
        assert!(
            dz <= 1e-5 * zscale,
            "{ctx}: z differs from clarabel by {dz:e}"
        );
    }

    fn uniform_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0))
    }

    fn random_spd(rng: &mut ChaCha8Rng, n: usize) -> DMatrix<f64> {
        let a = uniform_matrix(rng, n, n);
        let h = a.transpose() * &a + DMatrix::identity(n, n) * rng.random_range(0.05..1.0);
        // Exactly symmetric, as an assembled Hessian would be after symmetrisation.
        (&h + h.transpose()) * 0.5
    }

    struct Problem {
        h: DMatrix<f64>,
        g: DMatrix<f64>,
        f: Vec<f64>,
        b: Vec<f64>,
    }

    /// Feasible by construction: b = G z_feas + positive margin. A large f pushes the
    /// unconstrained optimum far outside, so several constraints end up active.
    fn random_problem(rng: &mut ChaCha8Rng, n: usize, m: usize, f_scale: f64) -> Problem {
        let h = random_spd(rng, n);
        let g = uniform_matrix(rng, m, n);
        let z_feas: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let gz = &g * DVector::from_vec(z_feas);
        let b = (0..m)
            .map(|i| gz[i] + rng.random_range(0.01..1.0))
            .collect();
        let f = (0..n)
            .map(|_| f_scale * rng.random_range(-1.0..1.0))
            .collect();
        Problem { h, g, f, b }
    }

    #[test]
    fn random_problems_match_clarabel_and_satisfy_kkt() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x005e_eda5);
        let mut total_active = 0;
        let mut max_active = 0;
        let mut with_active = 0;
        let mut drops = 0;
        let cases = 120;
        for case in 0..cases {
            let n = rng.random_range(5..30);
            let m = rng.random_range(10..150);
            let f_scale = [0.3, 3.0, 30.0, 300.0][case % 4];
            let pb = random_problem(&mut rng, n, m, f_scale);
            let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            assert_eq!((qp.n(), qp.m()), (n, m));
            let mut z = vec![0.0; n];
            let info = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            let ctx = format!("case {case} (n={n}, m={m}, |f|~{f_scale})");
            let r = clarabel(&pb.h, &pb.f, &pb.g, &pb.b);
            assert_matches_reference(&r, &info, &z, &ctx);
            assert_kkt(&qp, &pb.h, &pb.f, &pb.g, &pb.b, &z);
            let obj = objective(&pb.h, &pb.f, &z);
            assert!(
                (obj - info.objective).abs() <= 1e-9 * (1.0 + obj.abs()),
                "{ctx}: reported objective"
            );
            let q = qp.active_set().len();
            // Each iteration adds or drops one constraint, and q = adds − drops.
            let iters = info.iterations as usize;
            assert!(
                iters >= q && (iters - q).is_multiple_of(2),
                "{ctx}: {iters} iterations, {q} active"
            );
            drops += (iters - q) / 2;
            total_active += q;
            max_active = max_active.max(q);
            with_active += usize::from(q > 0);
        }
        // Guard against a generator that makes the test vacuous.
        assert!(
            with_active >= cases / 2,
            "only {with_active} problems had active constraints"
        );
        assert!(max_active >= 5, "largest active set only {max_active}");
        assert!(drops >= 10, "the drop path ran only {drops} times");
        eprintln!(
            "random: {total_active} active constraints in total, max {max_active}, {drops} drops"
        );
    }

    #[test]
    fn badly_scaled_hessian_still_matches_clarabel() {
        // MPC Hessians mix thrust and torque moves whose curvatures differ by orders of magnitude.
        let mut rng = ChaCha8Rng::seed_from_u64(31337);
        for case in 0..30 {
            let n = rng.random_range(5..25);
            let m = rng.random_range(10..120);
            let mut pb = random_problem(&mut rng, n, m, 30.0);
            let dscale: Vec<f64> = (0..n)
                .map(|_| 10f64.powf(rng.random_range(-2.5..2.5)))
                .collect();
            pb.h = DMatrix::from_fn(n, n, |i, j| dscale[i] * pb.h[(i, j)] * dscale[j]);
            let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let mut z = vec![0.0; n];
            let info = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            let r = clarabel(&pb.h, &pb.f, &pb.g, &pb.b);
            assert_matches_reference(&r, &info, &z, &format!("scaled H {case} (n={n}, m={m})"));
            assert_kkt(&qp, &pb.h, &pb.f, &pb.g, &pb.b, &z);
        }
    }

    #[test]
    fn unconstrained_optimum_takes_zero_iterations() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 12;
        let h = random_spd(&mut rng, n);
        let g = uniform_matrix(&mut rng, 40, n);
        let f: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let z0 = -h
            .clone()
            .cholesky()
            .unwrap()
            .solve(&DVector::from_column_slice(&f));
        // Every bound comfortably slack at z0.
        let gz = &g * &z0;
        let b: Vec<f64> = gz.iter().map(|v| v + 1.0).collect();
        let mut qp = ActiveSetQp::new(&h, &g).unwrap();
        let mut z = vec![0.0; n];
        let info = qp.solve(&f, &b, &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Solved);
        assert_eq!(info.iterations, 0);
        assert!(qp.active_set().is_empty() && qp.multipliers().is_empty());
        for i in 0..n {
            assert!(
                (z[i] - z0[i]).abs() <= 1e-10 * (1.0 + z0[i].abs()),
                "z[{i}] = {} vs {}",
                z[i],
                z0[i]
            );
        }
        let expected = objective(&h, &f, z0.as_slice());
        assert!((info.objective - expected).abs() <= 1e-10 * (1.0 + expected.abs()));
        // max_iter = 0 is enough when nothing is violated.
        assert_eq!(qp.solve(&f, &b, &mut z, 0).status, AsStatus::Solved);
    }

    #[test]
    fn contradictory_bounds_are_infeasible() {
        let h = DMatrix::from_element(1, 1, 1.0);
        let g = DMatrix::from_row_slice(2, 1, &[1.0, -1.0]);
        let mut qp = ActiveSetQp::new(&h, &g).unwrap();
        let mut z = [0.0];
        // z ≤ −1 and z ≥ 1.
        let info = qp.solve(&[0.0], &[-1.0, -1.0], &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Infeasible);
        assert_eq!(info.objective, f64::INFINITY);
        // Same shape, feasible: z ≤ 2, z ≥ 1 with f pulling to −∞ side ⇒ z = 1, λ = 3 − 1.
        let info = qp.solve(&[3.0], &[2.0, -1.0], &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Solved);
        assert!((z[0] - 1.0).abs() < 1e-12);
        assert_eq!(qp.active_set(), &[1]);
        assert!((qp.multipliers()[0] - 4.0).abs() < 1e-12);
    }

    #[test]
    fn random_infeasible_problem_agrees_with_clarabel() {
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        for case in 0..20 {
            let n = rng.random_range(5..20);
            let mut pb = random_problem(&mut rng, n, 60, 10.0);
            // Rows 0 and 1 become g·z ≤ −1 and −g·z ≤ −1, i.e. g·z ≥ 1: no z satisfies both.
            for j in 0..n {
                pb.g[(1, j)] = -pb.g[(0, j)];
            }
            pb.b[0] = -1.0;
            pb.b[1] = -1.0;
            let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let mut z = vec![0.0; n];
            let info = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            assert_eq!(info.status, AsStatus::Infeasible, "case {case}");
            let r = clarabel(&pb.h, &pb.f, &pb.g, &pb.b);
            assert!(
                matches!(
                    r.status,
                    SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible
                ),
                "case {case}: clarabel says {:?}",
                r.status
            );
            // The solver must recover fully on the next, feasible, call.
            pb.b[0] = 1e3;
            pb.b[1] = 1e3;
            let info = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            let r = clarabel(&pb.h, &pb.f, &pb.g, &pb.b);
            assert_matches_reference(&r, &info, &z, &format!("recovery {case}"));
            assert_kkt(&qp, &pb.h, &pb.f, &pb.g, &pb.b, &z);
        }
    }

    #[test]
    fn duplicated_and_rescaled_rows_still_solve() {
        let mut rng = ChaCha8Rng::seed_from_u64(1234);
        for case in 0..30 {
            let n = rng.random_range(5..20);
            let m = rng.random_range(10..60);
            let pb = random_problem(&mut rng, n, m, 30.0);
            // Every row twice, plus a 3× scaled copy of each: the constraint set is unchanged.
            let m2 = 3 * m;
            let g2 = DMatrix::from_fn(m2, n, |i, j| match i / m {
                0 | 1 => pb.g[(i % m, j)],
                _ => 3.0 * pb.g[(i % m, j)],
            });
            let b2: Vec<f64> = (0..m2)
                .map(|i| {
                    if i / m == 2 {
                        3.0 * pb.b[i % m]
                    } else {
                        pb.b[i % m]
                    }
                })
                .collect();
            let mut qp = ActiveSetQp::new(&pb.h, &g2).unwrap();
            let mut z = vec![0.0; n];
            let info = qp.solve(&pb.f, &b2, &mut z, MAX_ITER);
            let r = clarabel(&pb.h, &pb.f, &pb.g, &pb.b);
            assert_matches_reference(&r, &info, &z, &format!("duplicates {case}"));
            assert_kkt(&qp, &pb.h, &pb.f, &g2, &b2, &z);
        }
    }

    #[test]
    fn a_warm_start_finds_the_same_minimiser_and_a_right_guess_needs_one_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let mut warm_hits = 0;
        for case in 0..60 {
            let n = rng.random_range(4..25);
            let m = rng.random_range(10..120);
            let pb = random_problem(&mut rng, n, m, 30.0);
            let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let mut z = vec![0.0; n];
            let cold = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            if cold.status != AsStatus::Solved {
                continue;
            }
            let active = qp.active_set().to_vec();
            // Every constraint active at the end was added once at least, each addition after a scan.
            assert!(cold.scans as usize > active.len(), "case {case}: {} scans for {} active", cold.scans, active.len());
            let close = |a: &[f64], b: &[f64]| inf_norm(&a.iter().zip(b).map(|(x, y)| x - y).collect::<Vec<_>>()) <= 1e-9 * (1.0 + inf_norm(b));

            // The right guess: the same minimiser and active set, confirmed by a single scan.
            let mut zw = vec![0.0; n];
            let warm = qp.solve_from(&pb.f, &pb.b, &mut zw, MAX_ITER, &active);
            assert_eq!(warm.status, AsStatus::Solved, "case {case}");
            assert!(close(&zw, &z), "case {case}: warm {zw:?} cold {z:?}");
            assert_eq!(qp.active_set(), &active[..], "case {case}");
            if warm.scans == 1 {
                warm_hits += 1;
            }
            assert_kkt(&qp, &pb.h, &pb.f, &pb.g, &pb.b, &zw);

            // A neighbouring problem (the next step of an MPC) from the old set, and wrong or
            // garbage guesses (every row, rows out of range, repeats): always the minimiser.
            let f2: Vec<f64> = pb.f.iter().map(|v| v + rng.random_range(-0.05..0.05)).collect();
            let mut fresh = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let mut z2 = vec![0.0; n];
            assert_eq!(fresh.solve(&f2, &pb.b, &mut z2, MAX_ITER).status, AsStatus::Solved);
            let every: Vec<usize> = (0..m).collect();
            let garbage = [m + 3, 0, 0, usize::MAX];
            for guess in [&active[..], &every[..], &garbage[..]] {
                let mut zg = vec![0.0; n];
                let info = qp.solve_from(&f2, &pb.b, &mut zg, MAX_ITER, guess);
                assert_eq!(info.status, AsStatus::Solved, "case {case}");
                assert!(close(&zg, &z2), "case {case}, guess {guess:?}: {zg:?} vs {z2:?}");
                assert_kkt(&qp, &pb.h, &f2, &pb.g, &pb.b, &zg);
            }
        }
        assert!(warm_hits >= 50, "a right guess should need one scan almost always, got {warm_hits} of 60");
    }

    #[test]
    fn degenerate_vertex_with_redundant_active_constraint() {
        // z1 ≤ 0, z2 ≤ 0, z1 + z2 ≤ 0 all pass through the optimum z = 0.
        let h = DMatrix::identity(2, 2);
        let g = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let b = [0.0, 0.0, 0.0];
        let f = [-1.0, -2.0];
        let mut qp = ActiveSetQp::new(&h, &g).unwrap();
        let mut z = [9.0; 2];
        let info = qp.solve(&f, &b, &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Solved);
        assert!(inf_norm(&z) < 1e-12, "z = {z:?}");
        assert_kkt(&qp, &h, &f, &g, &b, &z);
    }

    #[test]
    fn infinite_rows_are_ignored() {
        let mut rng = ChaCha8Rng::seed_from_u64(4242);
        for case in 0..30 {
            let n = rng.random_range(5..30);
            let m = rng.random_range(10..150);
            let mut pb = random_problem(&mut rng, n, m, 30.0);
            for bi in pb.b.iter_mut() {
                if rng.random_bool(0.4) {
                    *bi = f64::INFINITY;
                }
            }
            let kept: Vec<usize> = (0..m).filter(|&i| pb.b[i].is_finite()).collect();
            let g_kept = DMatrix::from_fn(kept.len(), n, |i, j| pb.g[(kept[i], j)]);
            let b_kept: Vec<f64> = kept.iter().map(|&i| pb.b[i]).collect();
            let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let mut z = vec![0.0; n];
            let info = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
            let r = clarabel(&pb.h, &pb.f, &g_kept, &b_kept);
            assert_matches_reference(&r, &info, &z, &format!("infinite rows {case}"));
            assert!(qp.active_set().iter().all(|&i| pb.b[i].is_finite()));
            assert_kkt(&qp, &pb.h, &pb.f, &pb.g, &pb.b, &z);
        }
    }

    #[test]
    fn reused_solver_matches_fresh_solver() {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let (n, m) = (17, 120);
        let pb = random_problem(&mut rng, n, m, 30.0);
        let mut reused = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
        let mut z_reused = vec![0.0; n];
        let mut z_fresh = vec![0.0; n];
        for step in 0..200 {
            let f: Vec<f64> =
                pb.f.iter()
                    .map(|v| v + rng.random_range(-10.0..10.0))
                    .collect();
            let mut b: Vec<f64> =
                pb.b.iter()
                    .map(|v| v + rng.random_range(0.0..0.3))
                    .collect();
            let mut max_iter = MAX_ITER;
            // Interleave calls that end early, so leftover state would show up afterwards.
            match step % 10 {
                3 => {
                    b[0] = -1e6;
                    b[1] = f64::INFINITY;
                }
                6 => max_iter = 2,
                8 => b[5] = f64::NAN,
                _ => {}
            }
            let a = reused.solve(&f, &b, &mut z_reused, max_iter);
            let mut fresh = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
            let bfresh = fresh.solve(&f, &b, &mut z_fresh, max_iter);
            assert_eq!(a, bfresh, "step {step}");
            assert_eq!(z_reused, z_fresh, "step {step}");
            assert_eq!(reused.active_set(), fresh.active_set(), "step {step}");
            assert_eq!(reused.multipliers(), fresh.multipliers(), "step {step}");
            if a.status == AsStatus::Solved {
                assert_kkt(&reused, &pb.h, &f, &pb.g, &b, &z_reused);
            }
        }
    }

    #[test]
    fn the_avx2_build_and_the_portable_one_answer_alike_to_the_bit() {
        // `solve_from` runs the AVX2 build where the processor has it (as on the machines
        // that test this), so the portable build is called here directly, warm and cold.
        let mut rng = ChaCha8Rng::seed_from_u64(91);
        let (n, m) = (17, 239);
        let pb = random_problem(&mut rng, n, m, 30.0);
        let mut dispatched = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
        let mut portable = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
        let (mut z_d, mut z_p) = (vec![0.0; n], vec![0.0; n]);
        let mut warm: Vec<usize> = Vec::new();
        let mut solved = 0;
        for step in 0..300 {
            let f: Vec<f64> = pb.f.iter().map(|v| v + rng.random_range(-10.0..10.0)).collect();
            let b: Vec<f64> = pb.b.iter().map(|v| v + rng.random_range(0.0..0.3)).collect();
            let guess = if step % 3 == 0 { Vec::new() } else { warm.clone() };
            let a = dispatched.solve_from(&f, &b, &mut z_d, MAX_ITER, &guess);
            let c = portable.solve_from_here(&f, &b, &mut z_p, MAX_ITER, &guess);
            assert_eq!(a, c, "step {step}");
            let bits = |z: &[f64]| z.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&z_d), bits(&z_p), "step {step}");
            assert_eq!(dispatched.active_set(), portable.active_set(), "step {step}");
            let mult = |q: &ActiveSetQp| q.multipliers().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(mult(&dispatched), mult(&portable), "step {step}");
            solved += usize::from(a.status == AsStatus::Solved && a.iterations > 0);
            warm = dispatched.active_set().to_vec();
        }
        assert!(solved > 100, "only {solved} of 300 solves had an active constraint");
    }

    #[test]
    fn iteration_limit_is_reported() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pb = random_problem(&mut rng, 20, 100, 300.0);
        let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
        let mut z = vec![0.0; 20];
        let full = qp.solve(&pb.f, &pb.b, &mut z, MAX_ITER);
        assert_eq!(full.status, AsStatus::Solved);
        assert!(full.iterations >= 3, "only {} iterations", full.iterations);
        let limited = qp.solve(&pb.f, &pb.b, &mut z, 2);
        assert_eq!(limited.status, AsStatus::MaxIterations);
        assert_eq!(limited.iterations, 2);
        assert!(limited.objective.is_finite());
        assert!(qp.solve(&pb.f, &pb.b, &mut z, 0).status == AsStatus::MaxIterations);
    }

    #[test]
    fn non_finite_or_extreme_inputs_do_not_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pb = random_problem(&mut rng, 8, 30, 10.0);
        let mut qp = ActiveSetQp::new(&pb.h, &pb.g).unwrap();
        let mut z = vec![0.5; 8];
        let mut f = pb.f.clone();
        f[2] = f64::NAN;
        assert_eq!(
            qp.solve(&f, &pb.b, &mut z, MAX_ITER).status,
            AsStatus::Infeasible
        );
        f[2] = f64::INFINITY;
        assert_eq!(
            qp.solve(&f, &pb.b, &mut z, MAX_ITER).status,
            AsStatus::Infeasible
        );
        assert_eq!(z, vec![0.5; 8], "z must be untouched on rejected input");
        for bad in [f64::NAN, f64::NEG_INFINITY] {
            let mut b = pb.b.clone();
            b[4] = bad;
            assert_eq!(
                qp.solve(&pb.f, &b, &mut z, MAX_ITER).status,
                AsStatus::Infeasible
            );
        }
        // Absurd but finite magnitudes: any status is fine as long as there is no panic or hang
        // and a Solved answer is finite.
        for scale in [1e150, 1e300, 1e-300] {
            let f: Vec<f64> = pb.f.iter().map(|v| v * scale).collect();
            let b: Vec<f64> = pb.b.iter().map(|v| v * scale).collect();
            let info = qp.solve(&f, &b, &mut z, MAX_ITER);
            if info.status == AsStatus::Solved {
                assert!(z.iter().all(|v| v.is_finite()) && info.objective.is_finite());
            }
        }
    }

    #[test]
    fn zero_rows_constrain_only_b() {
        let h = DMatrix::identity(2, 2);
        let g = DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 1.0, 1.0]);
        let mut qp = ActiveSetQp::new(&h, &g).unwrap();
        let mut z = [0.0; 2];
        let info = qp.solve(&[-1.0, -1.0], &[0.5, 1.0], &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Solved);
        assert!(
            (z[0] - 0.5).abs() < 1e-12 && (z[1] - 0.5).abs() < 1e-12,
            "z = {z:?}"
        );
        assert_eq!(qp.active_set(), &[1]);
        let info = qp.solve(&[-1.0, -1.0], &[-0.5, 1.0], &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Infeasible);
    }

    #[test]
    fn constructor_rejects_bad_data() {
        let g = DMatrix::zeros(3, 2);
        assert_eq!(
            ActiveSetQp::new(&DMatrix::zeros(2, 3), &g).unwrap_err(),
            AsError::HessianNotSquare { rows: 2, cols: 3 }
        );
        assert_eq!(
            ActiveSetQp::new(&DMatrix::identity(3, 3), &g).unwrap_err(),
            AsError::ConstraintColumns {
                expected: 3,
                got: 2
            }
        );
        assert_eq!(
            ActiveSetQp::new(&DMatrix::zeros(0, 0), &DMatrix::zeros(0, 0)).unwrap_err(),
            AsError::Empty
        );
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            ActiveSetQp::new(&indefinite, &g),
            Err(AsError::NotPositiveDefinite { pivot: 1, .. })
        ));
        let singular = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        assert!(matches!(
            ActiveSetQp::new(&singular, &g),
            Err(AsError::NotPositiveDefinite { .. })
        ));
        let asym = DMatrix::from_row_slice(2, 2, &[2.0, 0.5, 0.0, 2.0]);
        assert!(matches!(
            ActiveSetQp::new(&asym, &g),
            Err(AsError::NotSymmetric { row: 0, col: 1, .. })
        ));
        let mut gnan = DMatrix::zeros(3, 2);
        gnan[(2, 1)] = f64::NAN;
        let err = ActiveSetQp::new(&DMatrix::identity(2, 2), &gnan).unwrap_err();
        assert!(matches!(
            err,
            AsError::NonFinite {
                matrix: "G",
                row: 2,
                col: 1,
                ..
            }
        ));
        assert!(err.to_string().contains("must be finite"));
        // No constraints at all is a valid (unconstrained) problem.
        let mut qp = ActiveSetQp::new(&DMatrix::identity(2, 2), &DMatrix::zeros(0, 2)).unwrap();
        let mut z = [0.0; 2];
        let info = qp.solve(&[1.0, -2.0], &[], &mut z, MAX_ITER);
        assert_eq!(info.status, AsStatus::Solved);
        assert_eq!(z, [-1.0, 2.0]);
    }

}
