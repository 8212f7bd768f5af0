//! The dense active-set solver against Clarabel on random strictly convex QPs shaped like the
//! engine's elastic subproblems.

use super::*;
use proptest::prelude::*;

/// A random elastic QP: 2 decision variables in a box, `k` slacks, `r` linear rows each
/// relaxed by one slack.
fn elastic_qp(h: [f64; 3], g: [f64; 2], rows: &[([f64; 2], f64)], k: usize) -> (Qp, Vec<f64>) {
    let n = 2 + k;
    let mut qp = Qp::new(n);
    // Positive-definite 2×2 block from a Cholesky-like factor.
    let (l11, l21, l22) = (h[0].abs() + 0.1, h[1], h[2].abs() + 0.1);
    qp.g[0][0] = l11 * l11;
    qp.g[0][1] = l11 * l21;
    qp.g[1][0] = l11 * l21;
    qp.g[1][1] = l21 * l21 + l22 * l22;
    qp.c[0] = g[0];
    qp.c[1] = g[1];
    for s in 0..k {
        qp.g[2 + s][2 + s] = 1e-3;
        qp.c[2 + s] = 100.0;
    }
    let mut row = vec![0.0; n];
    for (i, lim) in [(0usize, 1.0), (1usize, 0.5)] {
        row.iter_mut().for_each(|v| *v = 0.0);
        row[i] = 1.0;
        qp.push_row(&row, lim);
        row[i] = -1.0;
        qp.push_row(&row, lim);
    }
    for s in 0..k {
        row.iter_mut().for_each(|v| *v = 0.0);
        row[2 + s] = -1.0;
        qp.push_row(&row, 0.0);
    }
    let mut start = vec![0.0; n];
    for (idx, (coef, rhs)) in rows.iter().enumerate() {
        let s = idx % k;
        row.iter_mut().for_each(|v| *v = 0.0);
        row[0] = coef[0];
        row[1] = coef[1];
        row[2 + s] = -1.0;
        qp.push_row(&row, *rhs);
        start[2 + s] = f64::max(start[2 + s], -rhs);
    }
    (qp, start)
}

/// Checks the dense answer against Clarabel's. Where Clarabel stops at its iteration limit
/// (ill-conditioned Hessians make its interior-point iterates stall short of the tolerance), its
/// last iterate is still a point the dense optimum must not be worse than.
fn dense_agrees_with_reference(qp: &Qp, start: &[f64]) -> Result<(), TestCaseError> {
    let d = dense::solve(qp, start);
    let c = clarabel_backend::solve(qp);
    prop_assert_eq!(d.status, QpStatus::Solved, "dense");
    prop_assert!(qp.max_violation(&d.z) < 1e-9, "dense infeasible");
    let fd = qp.objective(&d.z);
    let fc = qp.objective(&c.z);
    match c.status {
        QpStatus::Solved => {
            prop_assert!(
                (fd - fc).abs() <= 1e-6 * (1.0 + fc.abs()),
                "objective dense {} clarabel {}",
                fd,
                fc
            );
            for i in 0..2 {
                prop_assert!(
                    (d.z[i] - c.z[i]).abs() < 1e-4,
                    "z[{}]: dense {} clarabel {}",
                    i,
                    d.z[i],
                    c.z[i]
                );
            }
        }
        QpStatus::IterationLimit => {
            prop_assert!(
                qp.max_violation(&c.z) < 1e-6,
                "clarabel's last iterate is infeasible"
            );
            prop_assert!(
                fd <= fc + 1e-9 * (1.0 + fc.abs()),
                "dense {} worse than clarabel's iterate {}",
                fd,
                fc
            );
        }
        QpStatus::Failed => prop_assert!(false, "clarabel failed on a feasible problem"),
    }
    Ok(())
}

proptest! {
    // A fixed seed: CI runs the same 1,000 cases every time (cases that once failed are kept in
    // proptest-regressions/ and as named tests below).
    #![proptest_config(ProptestConfig {
        cases: 1000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0a9c),
        ..ProptestConfig::default()
    })]
    #[test]
    fn dense_matches_clarabel(
        h in prop::array::uniform3(-3.0..3.0f64),
        g in prop::array::uniform2(-5.0..5.0f64),
        rows in prop::collection::vec((prop::array::uniform2(-2.0..2.0f64), -1.0..1.0f64), 1..7),
        k in 1usize..5,
    ) {
        let (qp, start) = elastic_qp(h, g, &rows, k);
        dense_agrees_with_reference(&qp, &start)?;
    }
}

#[test]
fn unconstrained_minimum_inside_the_box() {
    let (qp, start) = elastic_qp([1.0, 0.0, 1.0], [-0.1, 0.1], &[([1.0, 0.0], 10.0)], 1);
    let d = dense::solve(&qp, &start);
    // G = diag(1.21, 1.21): minimum at -c/G.
    assert!((d.z[0] - 0.1 / 1.21).abs() < 1e-12);
    assert!((d.z[1] + 0.1 / 1.21).abs() < 1e-12);
}

#[test]
fn infeasible_start_is_refused() {
    let (qp, _) = elastic_qp([1.0, 0.0, 1.0], [0.0, 0.0], &[([1.0, 0.0], -1.0)], 1);
    let d = dense::solve(&qp, &[0.0, 0.0, 0.0]);
    assert_eq!(d.status, QpStatus::Failed);
}

#[test]
fn degenerate_duplicate_rows_do_not_cycle() {
    // Found by the property test: zero rows duplicate the slacks' sign rows.
    let rows = [
        (
            [-1.9363728134236138, -0.07974768109890609],
            -0.12551379582909758,
        ),
        ([0.0, -1.0274437534643053], 0.0),
        ([0.0, 0.0], 0.0),
        ([0.0, 0.0], 0.0),
        (
            [0.4472984644035487, -1.122432632180068],
            -0.49221325892761064,
        ),
        (
            [-1.461926626564367, 0.6211058328988169],
            0.21715075953528434,
        ),
    ];
    let (qp, start) = elastic_qp([2.70801805277907, 0.0, 0.0], [0.0, 0.0], &rows, 2);
    let d = dense::solve(&qp, &start);
    let c = clarabel_backend::solve(&qp);
    assert_eq!(d.status, QpStatus::Solved, "{d:?}");
    assert!((qp.objective(&d.z) - qp.objective(&c.z)).abs() < 1e-6);
}

#[test]
fn an_ill_conditioned_hessian_that_stalls_clarabel() {
    // Found by the property test in CI: det(G) ≈ 0.04 against entries near 5; Clarabel stops at
    // its iteration limit 0.026 above the dense optimum.
    let rows = [
        (
            [-0.678838566359415, 0.3732421566309909],
            -0.7484608046317889,
        ),
        ([-1.9042480372436308, 0.4908120835044036], 0.0),
    ];
    let (qp, start) = elastic_qp(
        [-1.8741296609743217, 2.4465427672683218, 0.0],
        [-1.091828744771483, 4.078712772109116],
        &rows,
        2,
    );
    assert_eq!(
        clarabel_backend::solve(&qp).status,
        QpStatus::IterationLimit
    );
    dense_agrees_with_reference(&qp, &start).unwrap();
}
