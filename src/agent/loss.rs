//! The TD loss and its gradient with respect to Q(s, a), as pure functions:
//! on tensors (the autograd path records these) and on plain rows (the
//! direct path writes the gradient out).
//!
//! ```text
//! MSE:    loss = mean_i w_i (q_i − y_i)²           ∂loss/∂q_i = 2 w_i (q_i − y_i) / B
//! Huber:  loss = mean_i w_i huber_1(q_i − y_i)     ∂loss/∂q_i = w_i clamp(q_i − y_i, −1, 1) / B
//! ```
//! w_i is the row's importance weight under prioritised replay, else 1.

use tch::{Kind, Tensor};

use crate::config::Loss;

/// The mean TD loss of Q(s, a) against the targets y, both `[B]`.
pub fn td_loss(loss: Loss, q: &Tensor, y: &Tensor) -> Tensor {
    match loss {
        Loss::Mse => q.mse_loss(y, tch::Reduction::Mean),
        Loss::Huber => q.huber_loss(y, tch::Reduction::Mean, 1.0),
    }
}

/// As [`td_loss`], each row's loss times its importance weight when there
/// are weights (prioritised replay): mean_i w_i · loss(q_i, y_i).
pub fn weighted_td_loss(loss: Loss, q: &Tensor, y: &Tensor, weights: Option<&Tensor>) -> Tensor {
    let Some(w) = weights else {
        return td_loss(loss, q, y);
    };
    let each = match loss {
        Loss::Mse => q.mse_loss(y, tch::Reduction::None),
        Loss::Huber => q.huber_loss(y, tch::Reduction::None, 1.0),
    };
    (each * w).mean(Kind::Float)
}

/// ∂loss/∂q for one row whose difference q − y is `diff`, in a batch of
/// `batch` rows, times the row's importance `weight`.
pub fn row_gradient(loss: Loss, diff: f32, batch: usize, weight: f32) -> f32 {
    let g = match loss {
        Loss::Mse => diff * (2.0 / batch as f64) as f32,
        Loss::Huber => diff.clamp(-1.0, 1.0) * (1.0 / batch as f64) as f32,
    };
    g * weight
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each row's written-out gradient against autograd's on the same loss.
    #[test]
    fn the_row_gradient_is_autograds() {
        let q = [0.5f32, -2.0, 3.0, 0.1];
        let y = [1.0f32, 0.5, 0.0, 0.1];
        let w = [1.0f32, 0.5, 2.0, 1.0];
        for loss in [Loss::Mse, Loss::Huber] {
            for weighted in [false, true] {
                let qt = Tensor::from_slice(&q).set_requires_grad(true);
                let wt = Tensor::from_slice(&w);
                let l = weighted_td_loss(loss, &qt, &Tensor::from_slice(&y), weighted.then_some(&wt));
                l.backward();
                let want = Vec::<f32>::try_from(qt.grad()).unwrap_or_default();
                for i in 0..4 {
                    let weight = if weighted { w[i] } else { 1.0 };
                    let got = row_gradient(loss, q[i] - y[i], 4, weight);
                    assert!(
                        (got - want[i]).abs() <= 1e-6,
                        "{loss:?} row {i}: {got} against {}",
                        want[i]
                    );
                }
            }
        }
    }
}
