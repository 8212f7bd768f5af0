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
    let (mut working, mut w_len, mut in_w) = start_working_set(qp, &z, scale);
    let mut m = [[0.0; KKT + 1]; KKT];
    for it in 0..MAX_ITERATIONS {
        // Gradient at z.
        let mut grad = [0.0; MAX_VARS];
        for i in 0..n {
            grad[i] = qp.c[i] + (0..n).map(|j| qp.g[i][j] * z[j]).sum::<f64>();
        }
        // KKT system [G Aᵀ; A 0] [p; λ] = [−grad; 0].
        let k = n + w_len;
        // Only the k × (k + 1) corner is read, and every entry of it is written here, so the
        // matrix is zeroed once per solve, not once per iteration.
        for i in 0..n {
            m[i][..n].copy_from_slice(&qp.g[i][..n]);
            for (wi, &row) in working[..w_len].iter().enumerate() {
                m[i][n + wi] = qp.a[row][i];
                m[n + wi][i] = qp.a[row][i];
            }
            m[i][k] = -grad[i];
        }
        for wi in 0..w_len {
            m[n + wi][n..=k].fill(0.0);
        }
        let Some(x) = solve_linear(&mut m, k) else {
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
        if w_len == n || p_norm <= 1e-11 * z_norm {
            // Stationary on the working set: check the multipliers' signs.
            // Bland's rule against cycling on degenerate vertices: of the rows with a negative
            // multiplier, drop the one with the smallest index.
            let mut worst: Option<usize> = None;
            for wi in 0..w_len {
                if x[n + wi] < -1e-12 && worst.is_none_or(|w| working[wi] < working[w]) {
                    worst = Some(wi);
                }
            }
            match worst {
                None => {
                    return QpSolution {
                        status: QpStatus::Solved,
                        z,
                        iterations: it + 1,
                        used_reference: false,
                    }
                }
                Some(wi) => {
                    in_w[working[wi]] = false;
                    working.copy_within(wi + 1..w_len, wi);
                    w_len -= 1;
                }
            }
        } else {
            let mut alpha = 1.0;
            let mut blocking = None;
            for row in 0..qp.m {
                if in_w[row] {
                    continue;
                }
                let ap: f64 = (0..n).map(|j| qp.a[row][j] * p[j]).sum();
                if ap > 1e-14 {
                    let az: f64 = (0..n).map(|j| qp.a[row][j] * z[j]).sum();
                    let step = ((qp.b[row] - az) / ap).max(0.0);
                    // Ties go to the smallest index (rows are visited in order).
                    if step < alpha - 1e-15 {
                        alpha = step;
                        blocking = Some(row);
                    }
                }
            }
            for j in 0..n {
                z[j] += alpha * p[j];
            }
            if let Some(row) = blocking {
                if w_len == n {
                    // Cannot happen for independent rows; treat as numerical failure.
                    return QpSolution {
                        iterations: it + 1,
                        ..fail
                    };
                }
                working[w_len] = row;
                w_len += 1;
                in_w[row] = true;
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

/// Starts the working set with the bounds on single variables that hold with equality at `z`,
/// at most one per variable (so the rows are independent). Each of them would otherwise cost
/// an iteration of zero length: with a slack at zero and its penalty in the gradient, the
/// first step runs straight into that slack's bound. A working set of active, independent rows
/// is a valid start for the method (Nocedal & Wright §16.5); the optimum does not depend on it.
/// Returns the working rows, how many there are, and which rows are in.
fn start_working_set(
    qp: &Qp,
    z: &[f64; MAX_VARS],
    scale: f64,
) -> ([usize; MAX_VARS], usize, [bool; MAX_ROWS]) {
    let mut working = [0usize; MAX_VARS];
    let mut w_len = 0usize;
    let mut in_w = [false; MAX_ROWS];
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
        working[w_len] = row;
        w_len += 1;
        in_w[row] = true;
    }
    (working, w_len, in_w)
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
