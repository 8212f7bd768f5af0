//! An exact primal active-set method for small, strictly convex QPs with a known feasible
//! start (Nocedal & Wright, Algorithm 16.3), on stack arrays: no allocation, no clock.
//!
//! Every best-response subproblem is elastic (its slack variables absorb any violation), so a
//! feasible start always exists, and the Hessian is positive definite by construction. On such
//! problems of a handful of variables this is one to two orders of magnitude faster than an
//! interior-point solver's set-up and iterations; `tests.rs` checks it against Clarabel.

// Index loops over the small fixed arrays read more plainly than iterator chains here.
#![allow(clippy::needless_range_loop)]

use super::{Qp, QpSolution, QpStatus, MAX_ROWS, MAX_VARS};

const KKT: usize = MAX_VARS + MAX_VARS;
const MAX_ITERATIONS: u32 = 100;

/// Solves `qp` from the feasible point `start`.
pub fn solve(qp: &Qp, start: &[f64]) -> QpSolution {
    let n = qp.n;
    let mut z = [0.0; MAX_VARS];
    z[..n].copy_from_slice(&start[..n]);
    let fail = QpSolution {
        status: QpStatus::Failed,
        z,
        iterations: 0,
        used_reference: false,
    };
    let scale = 1.0 + qp.b[..qp.m].iter().fold(0.0f64, |m, b| m.max(b.abs()));
    if qp.max_violation(&z) > 1e-9 * scale {
        return fail;
    }
    let mut w = WorkingSet::start(qp, &z, scale);
    let mut m = [[0.0; KKT + 1]; KKT];
    for it in 0..MAX_ITERATIONS {
        let Some(x) = kkt_solve(qp, &z, &w, &mut m) else {
            return QpSolution {
                iterations: it,
                ..fail
            };
        };
        let p = &x[..n];
        let p_norm = p.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let z_norm = 1.0 + z[..n].iter().fold(0.0f64, |a, v| a.max(v.abs()));
        // With as many independent active rows as variables the step is zero by construction;
        // what the solve returns there is rounding.
        if w.len == n || p_norm <= 1e-11 * z_norm {
            // Stationary on the working set: optimal unless a multiplier is negative.
            match w.to_release(&x[n..]) {
                None => {
                    return QpSolution {
                        status: QpStatus::Solved,
                        z,
                        iterations: it + 1,
                        used_reference: false,
                    }
                }
                Some(wi) => w.remove(wi),
            }
        } else {
            let (alpha, blocking) = step_length(qp, &z, p, &w);
            for j in 0..n {
                z[j] += alpha * p[j];
            }
            if let Some(row) = blocking {
                if w.len == n {
                    // Cannot happen for independent rows; treat as numerical failure.
                    return QpSolution {
                        iterations: it + 1,
                        ..fail
                    };
                }
                w.add(row);
            }
        }
    }
    QpSolution {
        status: QpStatus::IterationLimit,
        z,
        iterations: MAX_ITERATIONS,
        used_reference: false,
    }
}

/// The step p and the working rows' multipliers λ at `z`: the KKT system
/// [G Aᵀ; A 0] [p; λ] = [−∇f(z); 0] over the working set, solved in `m`. None if it is
/// singular.
fn kkt_solve(
    qp: &Qp,
    z: &[f64; MAX_VARS],
    w: &WorkingSet,
    m: &mut [[f64; KKT + 1]; KKT],
) -> Option<[f64; KKT]> {
    let n = qp.n;
    let mut grad = [0.0; MAX_VARS];
    for i in 0..n {
        grad[i] = qp.c[i] + (0..n).map(|j| qp.g[i][j] * z[j]).sum::<f64>();
    }
    let k = n + w.len;
    // Only the k × (k + 1) corner is read, and every entry of it is written here, so the
    // matrix is zeroed once per solve, not once per iteration.
    for i in 0..n {
        m[i][..n].copy_from_slice(&qp.g[i][..n]);
        for (wi, &row) in w.rows[..w.len].iter().enumerate() {
            m[i][n + wi] = qp.a[row][i];
            m[n + wi][i] = qp.a[row][i];
        }
        m[i][k] = -grad[i];
    }
    for wi in 0..w.len {
        m[n + wi][n..=k].fill(0.0);
    }
    solve_linear(m, k)
}

/// How far along `p` from `z` the iterate may go (at most 1) before a row outside the working
/// set blocks it, and that row. Ties go to the smallest index (rows are visited in order).
fn step_length(qp: &Qp, z: &[f64; MAX_VARS], p: &[f64], w: &WorkingSet) -> (f64, Option<usize>) {
    let n = qp.n;
    let mut alpha = 1.0;
    let mut blocking = None;
    for row in 0..qp.m {
        if w.contains[row] {
            continue;
        }
        let ap: f64 = (0..n).map(|j| qp.a[row][j] * p[j]).sum();
        if ap > 1e-14 {
            let az: f64 = (0..n).map(|j| qp.a[row][j] * z[j]).sum();
            let step = ((qp.b[row] - az) / ap).max(0.0);
            if step < alpha - 1e-15 {
                alpha = step;
                blocking = Some(row);
            }
        }
    }
    (alpha, blocking)
}

/// The rows held with equality, linearly independent, so at most one per variable in number.
struct WorkingSet {
    rows: [usize; MAX_VARS],
    len: usize,
    /// Per row of the QP, whether it is in `rows`.
    contains: [bool; MAX_ROWS],
}

impl WorkingSet {
    /// Starts with the bounds on single variables that hold with equality at `z`, at most one
    /// per variable (so the rows are independent). Each of them would otherwise cost an
    /// iteration of zero length: with a slack at zero and its penalty in the gradient, the
    /// first step runs straight into that slack's bound. A working set of active, independent
    /// rows is a valid start for the method (Nocedal & Wright §16.5); the optimum does not
    /// depend on it.
    fn start(qp: &Qp, z: &[f64; MAX_VARS], scale: f64) -> Self {
        let mut w = WorkingSet {
            rows: [0usize; MAX_VARS],
            len: 0,
            contains: [false; MAX_ROWS],
        };
        let n = qp.n;
        let mut bounded = [false; MAX_VARS];
        for row in 0..qp.m {
            let a = &qp.a[row][..n];
            let mut nonzero = a.iter().enumerate().filter(|(_, v)| **v != 0.0);
            let (Some((var, _)), None) = (nonzero.next(), nonzero.next()) else {
                continue;
            };
            let residual = a[var] * z[var] - qp.b[row];
            if bounded[var] || residual.abs() > 1e-12 * scale {
                continue;
            }
            bounded[var] = true;
            w.add(row);
        }
        w
    }

    fn add(&mut self, row: usize) {
        self.rows[self.len] = row;
        self.len += 1;
        self.contains[row] = true;
    }

    /// Drops the `wi`-th working row.
    fn remove(&mut self, wi: usize) {
        self.contains[self.rows[wi]] = false;
        self.rows.copy_within(wi + 1..self.len, wi);
        self.len -= 1;
    }

    /// Of the working rows with a negative multiplier in `lambda`, the one to drop: the
    /// smallest row index (Bland's rule, against cycling on degenerate vertices). None at
    /// the optimum.
    fn to_release(&self, lambda: &[f64]) -> Option<usize> {
        let mut worst: Option<usize> = None;
        for wi in 0..self.len {
            if lambda[wi] < -1e-12 && worst.is_none_or(|w| self.rows[wi] < self.rows[w]) {
                worst = Some(wi);
            }
        }
        worst
    }
}

/// Gaussian elimination with partial pivoting on the augmented `k × (k+1)` matrix `m`.
fn solve_linear(m: &mut [[f64; KKT + 1]; KKT], k: usize) -> Option<[f64; KKT]> {
    let scale = m[..k].iter().fold(0.0f64, |a, row| {
        row[..k].iter().fold(a, |a, v| a.max(v.abs()))
    });
    let tiny = 1e-13 * scale.max(1e-300);
    for col in 0..k {
        let piv = (col..k)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .expect("non-empty range");
        if m[piv][col].abs() <= tiny {
            return None;
        }
        if piv != col {
            let (upper, lower) = m.split_at_mut(piv);
            upper[col][col..=k].swap_with_slice(&mut lower[0][col..=k]);
        }
        for r in col + 1..k {
            let f = m[r][col] / m[col][col];
            if f != 0.0 {
                for c in col..=k {
                    m[r][c] -= f * m[col][c];
                }
            }
        }
    }
    let mut x = [0.0; KKT];
    for r in (0..k).rev() {
        let mut v = m[r][k];
        for c in r + 1..k {
            v -= m[r][c] * x[c];
        }
        x[r] = v / m[r][r];
    }
    Some(x)
}
