//! Small dense convex QPs, `min ½zᵀGz + cᵀz  s.t.  Az ≤ b`, the subproblems of every best
//! response, with two interchangeable solvers: Clarabel (the reference) and an exact dense
//! active-set method ([`dense`]) that is faster on problems of this size. Tests hold the two
//! to the same answers.

pub mod clarabel_backend;
pub mod dense;

use crate::config::QpBackend;

/// Largest number of variables a subproblem may have.
pub const MAX_VARS: usize = 8;
/// Largest number of inequality rows a subproblem may have.
pub const MAX_ROWS: usize = 24;

/// A QP with `n` variables and `m` rows, stored densely (row-major).
#[derive(Debug, Clone)]
pub struct Qp {
    pub n: usize,
    pub m: usize,
    /// Symmetric positive-definite Hessian, `n × n`.
    pub g: [[f64; MAX_VARS]; MAX_VARS],
    pub c: [f64; MAX_VARS],
    pub a: [[f64; MAX_VARS]; MAX_ROWS],
    pub b: [f64; MAX_ROWS],
}

impl Qp {
    /// An empty problem with `n` variables.
    pub fn new(n: usize) -> Qp {
        assert!(n <= MAX_VARS);
        Qp {
            n,
            m: 0,
            g: [[0.0; MAX_VARS]; MAX_VARS],
            c: [0.0; MAX_VARS],
            a: [[0.0; MAX_VARS]; MAX_ROWS],
            b: [0.0; MAX_ROWS],
        }
    }

    /// Appends the row `row · z ≤ rhs`.
    pub fn push_row(&mut self, row: &[f64], rhs: f64) {
        assert!(self.m < MAX_ROWS, "too many QP rows");
        let mut r = [0.0; MAX_VARS];
        r[..row.len()].copy_from_slice(row);
        self.a[self.m] = r;
        self.b[self.m] = rhs;
        self.m += 1;
    }

    /// The objective at `z`.
    pub fn objective(&self, z: &[f64]) -> f64 {
        let mut f = 0.0;
        for i in 0..self.n {
            f += self.c[i] * z[i];
            for j in 0..self.n {
                f += 0.5 * z[i] * self.g[i][j] * z[j];
            }
        }
        f
    }

    /// The largest row violation at `z` (0 when feasible).
    pub fn max_violation(&self, z: &[f64]) -> f64 {
        (0..self.m)
            .map(|k| {
                let lhs: f64 = (0..self.n).map(|j| self.a[k][j] * z[j]).sum();
                lhs - self.b[k]
            })
            .fold(0.0, f64::max)
    }
}

/// How a QP solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Converged to the optimum within the solver's tolerances.
    Solved,
    /// Stopped at the iteration limit; the iterate is feasible but may not be optimal.
    IterationLimit,
    /// The solver failed (numerical trouble, or no feasible start); no solution.
    Failed,
}

/// A QP solution.
#[derive(Debug, Clone, Copy)]
pub struct QpSolution {
    pub status: QpStatus,
    pub z: [f64; MAX_VARS],
    pub iterations: u32,
    /// The dense method did not finish and Clarabel answered instead.
    pub used_reference: bool,
}

/// Solves `qp` with the chosen backend. `start` must be feasible for the dense method (the
/// elastic subproblems always have one); Clarabel ignores it. Should the dense method not
/// finish (a degenerate problem it cannot settle within its iteration cap), Clarabel solves
/// the same problem and the solution says so.
pub fn solve(qp: &Qp, start: &[f64], backend: QpBackend) -> QpSolution {
    match backend {
        QpBackend::Dense => {
            let d = dense::solve(qp, start);
            if d.status == QpStatus::Solved {
                d
            } else {
                QpSolution {
                    used_reference: true,
                    ..clarabel_backend::solve(qp)
                }
            }
        }
        QpBackend::Clarabel => clarabel_backend::solve(qp),
    }
}

#[cfg(test)]
mod tests;
