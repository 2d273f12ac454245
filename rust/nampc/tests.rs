use super::*;
use crate::narmax::{IncrementSpec, Structure, Target};
use crate::test_support::Lcg;
use nalgebra::{DMatrix, DVector};

/// A linear ARX model in level form for two outputs and two inputs.
fn arx() -> (System, Vec<Vec<f64>>) {
    let names0 = [
        "y1[k-1]", "y1[k-2]", "y2[k-1]", "u1[k-1]", "u1[k-2]", "u2[k-1]",
    ];
    let names1 = [
        "y2[k-1]", "y2[k-2]", "y1[k-1]", "u2[k-1]", "u2[k-2]", "u1[k-1]",
    ];
    let s0 = Structure::from_names(&names0, 0, 2, 2, Target::Level).unwrap();
    let s1 = Structure::from_names(&names1, 1, 2, 2, Target::Level).unwrap();
    let th0 = vec![1.2, -0.35, 0.05, 0.4, 0.1, 0.08];
    let th1 = vec![1.1, -0.3, -0.04, 0.5, 0.05, 0.1];
    (System::new(vec![s0, s1]).unwrap(), vec![th0, th1])
}

fn history() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let y = vec![0.1, 0.05, 0.12, 0.07];
    let u = vec![0.2, -0.1, 0.25, -0.05];
    let e = vec![0.0; 4];
    (y, u, e)
}

fn reference(np: usize) -> Vec<f64> {
    (0..np)
        .flat_map(|j| [0.5 + 0.01 * j as f64, -0.3 + 0.005 * j as f64])
        .collect()
}

#[test]
fn unconstrained_step_equals_the_closed_form() {
    closed_form_with_first_costed_step(1);
}

#[test]
fn uncosted_leading_steps_drop_out_of_the_closed_form() {
    closed_form_with_first_costed_step(5);
    closed_form_with_first_costed_step(12);
}

/// The step against the weighted least-squares closed form whose tracking weights are zero on
/// the rows of the steps before `horizon_start` (N1).
fn closed_form_with_first_costed_step(horizon_start: usize) {
    let (sys, th) = arx();
    let mut st = NampcSettings::defaults(2, 2);
    st.horizon = 12;
    st.horizon_start = horizon_start;
    st.blocks = vec![1, 2, 3];
    st.q = vec![1.0, 2.0];
    st.r_u = vec![0.3, 0.2];
    st.r_du = vec![0.1, 0.05];
    let (y, u, e) = history();
    let np = st.horizon;
    let r = reference(np);
    let mut mpc = Nampc::new(sys.clone(), st.clone()).unwrap();
    let mut sol = mpc.new_solution();
    mpc.solve(&th, History::new(&y, &u, &e, 2), &r, &mut sol)
        .unwrap();
    assert_eq!(sol.status, Status::Optimal);
    assert_eq!(sol.iterations, 1);

    // closed form from the linear model: build K by unit moves (exact for a linear model)
    let nv = 6;
    let free = sys
        .predict_moves(&th, History::new(&y, &u, &e, 2), &[0.0; 6], np, &st.blocks)
        .unwrap()
        .0;
    let mut k = DMatrix::zeros(np * 2, nv);
    for v in 0..nv {
        let mut d = [0.0; 6];
        d[v] = 1.0;
        let yv = sys
            .predict_moves(&th, History::new(&y, &u, &e, 2), &d, np, &st.blocks)
            .unwrap()
            .0;
        for i in 0..np * 2 {
            k[(i, v)] = yv[i] - free[i];
        }
    }
    let skip = (horizon_start - 1) * 2;
    let q = DMatrix::from_diagonal(&DVector::from_iterator(
        np * 2,
        (0..np * 2).map(|i| if i < skip { 0.0 } else { st.q[i % 2] }),
    ));
    let mut t = DMatrix::zeros(nv, nv);
    for j in 0..2 {
        for a in 0..3 {
            for b in 0..=a {
                t[(j * 3 + a, j * 3 + b)] = 1.0;
            }
        }
    }
    let ru = DMatrix::from_diagonal(&DVector::from_iterator(nv, (0..nv).map(|i| st.r_u[i / 3])));
    let rdu = DMatrix::from_diagonal(&DVector::from_iterator(nv, (0..nv).map(|i| st.r_du[i / 3])));
    let uprev = DVector::from_iterator(nv, (0..nv).map(|i| u[2 + i / 3]));
    let rr = DVector::from_column_slice(&r);
    let yf = DVector::from_column_slice(&free);
    let lhs = k.transpose() * &q * &k + t.transpose() * &ru * &t + &rdu;
    let rhs = k.transpose() * &q * (rr - yf) - t.transpose() * &ru * &uprev;
    let want = lhs.lu().solve(&rhs).unwrap();
    for v in 0..nv {
        assert!(
            (sol.du[v] - want[v]).abs() < 1e-10 * (1.0 + want[v].abs()),
            "{:?} vs {want}",
            sol.du
        );
    }
    assert!((sol.u[0] - (u[2] + sol.du[0])).abs() < 1e-15);
    assert!((sol.u[1] - (u[3] + sol.du[3])).abs() < 1e-15);
    // the reported cost is the cost of the reported moves
    let yhat = DVector::from_column_slice(&sol.predicted);
    let dvec = DVector::from_column_slice(&sol.du);
    let umoves = &uprev + &t * &dvec;
    let resid = DVector::from_column_slice(&r) - yhat;
    let want_cost = (resid.transpose() * &q * &resid)[0]
        + (umoves.transpose() * &ru * &umoves)[0]
        + (dvec.transpose() * &rdu * &dvec)[0];
    assert!((sol.cost - want_cost).abs() < 1e-12 * (1.0 + want_cost));
}

#[test]
fn limits_hold() {
    let (sys, th) = arx();
    let (y, u, e) = history();
    let mut st = NampcSettings::defaults(2, 2);
    st.horizon = 15;
    st.blocks = vec![2, 3, 4];
    st.r_u = vec![0.01, 0.01];
    st.u_min = vec![-0.3, -0.2];
    st.u_max = vec![0.4, 0.3];
    st.du_max = vec![0.1, 0.08];
    st.gn_iterations = 3;
    let r = reference(15);
    let mut mpc = Nampc::new(sys, st.clone()).unwrap();
    let mut sol = mpc.new_solution();
    mpc.solve(&th, History::new(&y, &u, &e, 2), &r, &mut sol)
        .unwrap();
    assert_eq!(sol.status, Status::Constrained);
    for j in 0..2 {
        let mut level = u[2 + j];
        for m in 0..3 {
            let d = sol.du[j * 3 + m];
            assert!(d.abs() <= st.du_max[j] + 1e-12, "{:?}", sol.du);
            level += d;
            assert!(level <= st.u_max[j] + 1e-12 && level >= st.u_min[j] - 1e-12);
        }
    }
    // u_prev outside the limits is a setting error
    let bad_u = vec![0.2, -0.1, 0.5, -0.05];
    assert!(matches!(
        mpc.solve(&th, History::new(&y, &bad_u, &e, 2), &r, &mut sol),
        Err(CoreError::Setting(_))
    ));
}

#[test]
fn settings_are_validated() {
    let (sys, _) = arx();
    let base = NampcSettings::defaults(2, 2);
    let mut bad = Vec::new();
    let mut s = base.clone();
    s.horizon = 2;
    bad.push(s);
    let mut s = base.clone();
    s.blocks = vec![];
    bad.push(s);
    let mut s = base.clone();
    s.blocks = vec![10, 10, 11];
    bad.push(s);
    let mut s = base.clone();
    s.q = vec![1.0, -1.0];
    bad.push(s);
    let mut s = base.clone();
    s.r_u = vec![1.0];
    bad.push(s);
    let mut s = base.clone();
    s.u_min = vec![1.0, 0.0];
    s.u_max = vec![0.0, 0.0];
    bad.push(s);
    let mut s = base.clone();
    s.du_max = vec![0.0, 1.0];
    bad.push(s);
    let mut s = base.clone();
    s.gn_iterations = 0;
    bad.push(s);
    let mut s = base.clone();
    s.horizon_start = 0;
    bad.push(s);
    let mut s = base.clone();
    s.horizon_start = base.horizon + 1;
    bad.push(s);
    for s in bad {
        assert!(Nampc::new(sys.clone(), s.clone()).is_err(), "{s:?}");
    }
    let mut last = base.clone();
    last.horizon_start = base.horizon;
    assert!(Nampc::new(sys.clone(), last).is_ok());
    assert!(Nampc::new(sys, base).is_ok());
}

#[test]
fn the_reference_before_the_first_costed_step_does_not_matter() {
    let (sys, th) = arx();
    let (y, u, e) = history();
    let mut st = NampcSettings::defaults(2, 2);
    st.horizon = 15;
    st.horizon_start = 4;
    st.u_min = vec![-0.3, -0.2];
    st.u_max = vec![0.4, 0.3];
    st.gn_iterations = 3;
    let r = reference(15);
    let mut shifted = r.clone();
    for v in &mut shifted[..3 * 2] {
        *v += 0.7;
    }
    let mut mpc = Nampc::new(sys, st).unwrap();
    let (mut a, mut b) = (mpc.new_solution(), mpc.new_solution());
    mpc.solve(&th, History::new(&y, &u, &e, 2), &r, &mut a)
        .unwrap();
    mpc.solve(&th, History::new(&y, &u, &e, 2), &shifted, &mut b)
        .unwrap();
    assert_eq!(a, b);
    // while a costed step's reference does move the solution
    let mut costed = r.clone();
    costed[3 * 2] += 0.7;
    mpc.solve(&th, History::new(&y, &u, &e, 2), &costed, &mut b)
        .unwrap();
    assert!(a.du.iter().zip(&b.du).any(|(x, z)| (x - z).abs() > 1e-6));
}

#[test]
fn gauss_newton_reduces_the_cost_on_a_nonlinear_model() {
    let spec = IncrementSpec {
        nonlinear: true,
        ..IncrementSpec::default()
    };
    let s0 = Structure::increment(0, spec).unwrap();
    let s1 = Structure::increment(1, spec).unwrap();
    let sys = System::new(vec![s0, s1]).unwrap();
    let th0 = vec![
        0.5, -0.1, 0.02, 0.0, 0.3, 0.1, 0.05, 0.0, 0.8, 0.2, 0.1, -0.1,
    ];
    let th1 = vec![
        0.4, -0.1, 0.01, 0.0, 0.05, 0.0, 0.4, 0.1, 0.1, -0.2, 0.6, 0.3,
    ];
    let th = vec![th0, th1];
    let y = vec![0.0, 0.0, 0.01, 0.0, 0.02, 0.01];
    let u = vec![0.0, 0.0, 0.1, 0.05, 0.1, 0.05];
    let e = vec![0.0; 6];
    let r = reference(20);
    let mut costs = Vec::new();
    for gn in [1, 2, 5] {
        let mut st = NampcSettings::defaults(2, 2);
        st.horizon = 20;
        st.gn_iterations = gn;
        let mut mpc = Nampc::new(sys.clone(), st).unwrap();
        let mut sol = mpc.new_solution();
        mpc.solve(&th, History::new(&y, &u, &e, 3), &r, &mut sol)
            .unwrap();
        assert_ne!(sol.status, Status::Fallback);
        assert_eq!(sol.iterations, gn);
        costs.push(sol.cost);
    }
    assert!(costs[2] <= costs[0] + 1e-12, "{costs:?}");
}

#[test]
fn every_solution_satisfies_every_box_whatever_its_status() {
    let spec = IncrementSpec {
        nonlinear: true,
        ..IncrementSpec::default()
    };
    let s0 = Structure::increment(0, spec).unwrap();
    let s1 = Structure::increment(1, spec).unwrap();
    let sys = System::new(vec![s0, s1]).unwrap();
    let mut rng = Lcg(17);
    let mut seen = std::collections::HashMap::new();
    for case in 0..3000 {
        let th: Vec<Vec<f64>> = (0..2)
            .map(|_| (0..12).map(|_| 0.6 * rng.next()).collect())
            .collect();
        let mut st = NampcSettings::defaults(2, 2);
        st.horizon = 5 + (case % 20);
        st.blocks = vec![1 + case % 2; 1 + case % 4];
        st.gn_iterations = 1 + case % 3;
        st.r_u = vec![1e-3 * rng.next().abs(); 2];
        st.r_du = vec![1e-2 * rng.next().abs(); 2];
        let lo: Vec<f64> = (0..2).map(|_| -0.05 - rng.next().abs()).collect();
        let hi: Vec<f64> = (0..2).map(|_| 0.05 + rng.next().abs()).collect();
        st.u_min = lo.clone();
        st.u_max = hi.clone();
        st.du_max = (0..2).map(|_| 1e-3 + 0.05 * rng.next().abs()).collect();
        if case % 3 == 0 {
            st.du_max = vec![f64::INFINITY; 2];
        }
        let u_prev: Vec<f64> = (0..2)
            .map(|j| lo[j] + (hi[j] - lo[j]) * 0.5 * (1.0 + rng.next()))
            .collect();
        let y: Vec<f64> = (0..6).map(|_| 0.1 * rng.next()).collect();
        let mut u: Vec<f64> = (0..6).map(|_| 0.1 * rng.next()).collect();
        u[4..6].copy_from_slice(&u_prev);
        let e = vec![0.0; 6];
        let amp = if case % 3 == 0 { 1e-3 } else { 3.0 };
        let r: Vec<f64> = (0..2 * st.horizon).map(|_| amp * rng.next()).collect();
        let mut mpc = Nampc::new(sys.clone(), st.clone()).unwrap();
        // QP iteration caps from 1 (cut off almost every QP) to the default
        mpc.set_qp_iteration_limit(if case % 5 == 4 {
            None
        } else {
            Some(1 + case % 5)
        });
        let mut sol = mpc.new_solution();
        mpc.solve(&th, History::new(&y, &u, &e, 3), &r, &mut sol)
            .unwrap();
        *seen.entry(sol.status.name()).or_insert(0) += 1;
        let nc = st.moves();
        for j in 0..2 {
            let mut level = u_prev[j];
            for m in 0..nc {
                let d = sol.du[j * nc + m];
                assert!(
                    d.abs() <= st.du_max[j] + 1e-12,
                    "case {case}, {:?}: du {d} > {}",
                    sol.status,
                    st.du_max[j]
                );
                level += d;
                assert!(
                    level <= hi[j] + 1e-12 && level >= lo[j] - 1e-12,
                    "case {case}, {:?}: u {level} outside [{}, {}]",
                    sol.status,
                    lo[j],
                    hi[j]
                );
            }
            assert!(sol.u[j] >= lo[j] && sol.u[j] <= hi[j]);
            assert!((sol.u[j] - u_prev[j]).abs() <= st.du_max[j] + 1e-12);
        }
    }
    for status in ["iteration_limit", "constrained", "optimal"] {
        assert!(seen.get(status).copied().unwrap_or(0) > 20, "{seen:?}");
    }
}

#[test]
fn non_finite_predictions_fall_back() {
    let s0 = Structure::from_names(&["y1[k-1]^9"], 0, 1, 1, Target::Level).unwrap();
    let sys = System::new(vec![s0]).unwrap();
    let th = vec![vec![1e300]];
    let mut st = NampcSettings::defaults(1, 1);
    st.horizon = 5;
    st.blocks = vec![1];
    let mut mpc = Nampc::new(sys, st).unwrap();
    let mut sol = mpc.new_solution();
    mpc.solve(
        &th,
        History::new(&[10.0], &[0.5], &[0.0], 1),
        &[0.0; 5],
        &mut sol,
    )
    .unwrap();
    assert_eq!(sol.status, Status::Fallback);
    assert_eq!(sol.du, vec![0.0]);
    assert_eq!(sol.u, vec![0.5]);
    assert_eq!(sol.iterations, 0);
}
