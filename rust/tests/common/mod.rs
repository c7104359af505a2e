//! Helpers shared by the integration tests.

use mpctune::{Controller, Model};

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
