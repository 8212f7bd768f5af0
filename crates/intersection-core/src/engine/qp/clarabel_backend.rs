//! The reference QP solver: Clarabel's interior-point method on the same dense problem.
//!
//! Settings are explicit (Clarabel defaults to verbose output, 200 iterations and no time
//! limit); the time limit stays infinite so that the engine's answer never depends on the clock.

use super::{Qp, QpSolution, QpStatus, MAX_VARS};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};

/// Solves `qp` with Clarabel.
pub fn solve(qp: &Qp) -> QpSolution {
    let failed = QpSolution {
        status: QpStatus::Failed,
        z: [0.0; MAX_VARS],
        iterations: 0,
        used_reference: false,
    };
    let n = qp.n;
    // P: upper triangle, column by column, explicit entries only.
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
    for j in 0..n {
        for i in 0..=j {
            if qp.g[i][j] != 0.0 {
                rowval.push(i);
                nzval.push(qp.g[i][j]);
            }
        }
        colptr.push(rowval.len());
    }
    let p = CscMatrix::new(n, n, colptr, rowval, nzval);
    let (mut colptr, mut rowval, mut nzval) = (vec![0usize], Vec::new(), Vec::new());
    for j in 0..n {
        for k in 0..qp.m {
            if qp.a[k][j] != 0.0 {
                rowval.push(k);
                nzval.push(qp.a[k][j]);
            }
        }
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(qp.m, n, colptr, rowval, nzval);
    let q = qp.c[..n].to_vec();
    let b = qp.b[..qp.m].to_vec();
    let cones = [NonnegativeConeT(qp.m)];
    let Ok(settings) = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(100)
        .time_limit(f64::INFINITY)
        .tol_gap_abs(1e-10)
        .tol_gap_rel(1e-10)
        .tol_feas(1e-10)
        .build()
    else {
        return failed;
    };
    let Ok(mut solver) = DefaultSolver::new(&p, &q, &a, &b, &cones, settings) else {
        return failed;
    };
    solver.solve();
    let status = match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => QpStatus::Solved,
        SolverStatus::MaxIterations => QpStatus::IterationLimit,
        _ => return failed,
    };
    let mut z = [0.0; MAX_VARS];
    z[..n].copy_from_slice(&solver.solution.x[..n]);
    QpSolution {
        status,
        z,
        iterations: solver.solution.iterations,
        used_reference: false,
    }
}
