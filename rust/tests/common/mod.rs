//! Helpers shared by the integration tests.

use mpctune::{Controller, Model};
use proptest::test_runner::{Config as ProptestConfig, RngSeed};

/// Seed of the property tests unless exploration is asked for.
pub const PROPTEST_SEED: u64 = 20261213;

/// Whether `MPCTUNE_EXPLORE` asks for exploration (set, non-empty and not `0`).
pub fn explore(value: Option<&str>) -> bool {
    value.is_some_and(|v| !v.is_empty() && v != "0")
}

/// The fixed seed to use, or `None` for proptest's own choice: random when exploring, the
/// `PROPTEST_RNG_SEED` variable when that is set.
pub fn fixed_seed(explore_var: Option<&str>, proptest_seed_set: bool) -> Option<u64> {
    (!explore(explore_var) && !proptest_seed_set).then_some(PROPTEST_SEED)
}

/// Base proptest config: a fixed RNG seed, so that `cargo test` draws the same cases on every
/// run and machine. `MPCTUNE_EXPLORE=1` (or an explicit `PROPTEST_RNG_SEED`) opts in to new
/// cases.
pub fn proptest_config() -> ProptestConfig {
    let mut cfg = ProptestConfig::default(); // reads the PROPTEST_* variables
    let explore_var = std::env::var("MPCTUNE_EXPLORE").ok();
    let seed_set = std::env::var_os("PROPTEST_RNG_SEED").is_some();
    if let Some(seed) = fixed_seed(explore_var.as_deref(), seed_set) {
        cfg.rng_seed = RngSeed::Fixed(seed);
    }
    cfg
}

/// Bitwise snapshot of everything observable of a controller: `Qy`, `C̃`, `ŷ`, `e_k`, the last
/// input, the step count and the status.
pub fn snapshot<M: Model>(ctrl: &Controller<M>) -> Vec<u64> {
    let mut out = Vec::new();
    let qy = ctrl.qy();
    for j in 0..qy.ncols() {
        for i in 0..qy.nrows() {
            out.push(qy[(i, j)].to_bits());
        }
    }
    if let Some(c) = ctrl.covariance() {
        for j in 0..c.ncols() {
            for i in 0..c.nrows() {
                out.push(c[(i, j)].to_bits());
            }
        }
    }
    out.extend(ctrl.prediction().iter().map(|v| v.to_bits()));
    out.extend(ctrl.prediction_error().iter().map(|v| v.to_bits()));
    out.extend(ctrl.last_input().iter().map(|v| v.to_bits()));
    out.push(ctrl.steps());
    out.push(ctrl.status() as u64);
    out
}
