//! MPC problem files (`aorta mpc solve --problem`, `aorta mpc modulate --input`): arbitrary
//! JSON through the request parsers and the problem's validation. It never panics; an accepted
//! problem of a short horizon is solved by both solvers, which end with finite inputs.
#![no_main]

use aorta_mpc::alm::{Mbal, MbalSettings};
use aorta_mpc::request::{ModulateRequest, SolveRequest};
use aorta_mpc::solver::{NoClock, SolverSettings};
use aorta_mpc::sqp::Sqp;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(r) = serde_json::from_str::<ModulateRequest>(text) {
        let _ = r.evaluate();
    }
    let Ok(r) = serde_json::from_str::<SolveRequest>(text) else { return };
    let Ok((problem, initial)) = r.problem() else { return };
    if problem.horizon <= 3 {
        // Iteration limits only: the fuzzer's clock is not the point.
        let settings = SolverSettings::default();
        let sqp = Sqp::new(settings).solve(&problem, initial.as_deref(), &NoClock);
        let mbal = Mbal::new(settings, MbalSettings::default()).solve(&problem, initial.as_deref(), &NoClock);
        for s in [sqp, mbal] {
            assert!(s.u.iter().all(|u| u.is_finite()), "non-finite input: {s:?}");
        }
    }
});
