//! C51's target (Bellemare et al. 2017, Algorithm 1): the next state's
//! return distribution, shifted and shrunk by the Bellman update, put back
//! onto the fixed atoms by splitting each atom's mass between its two
//! neighbours.
//!
//! ```text
//! T z_j = clamp(r + d · z_j, v_min, v_max),   d = γ^m (1 − terminated)
//! b_j = (T z_j − v_min) / Δz,   l = ⌊b_j⌋,  u = ⌈b_j⌉
//! m_l += p_j (u − b_j),   m_u += p_j (b_j − l)     (all of p_j to l when b_j is whole)
//! loss = − Σ_i m_i log p_i(s, a)
//! ```

use tch::{Kind, Tensor};

/// The projection of `next_probs` `[B, N]` (on atoms `support` `[N]`,
/// evenly spaced) through y = r + d·z, `rewards` and `discounts` `[B]`,
/// back onto the atoms: `[B, N]`, each row summing to 1.
pub fn project(next_probs: &Tensor, rewards: &Tensor, discounts: &Tensor, support: &Tensor) -> Tensor {
    let atoms = support.size()[0];
    let (v_min, v_max) = (support.double_value(&[0]), support.double_value(&[atoms - 1]));
    let delta = (v_max - v_min) / (atoms - 1) as f64;
    let shifted = (rewards.unsqueeze(1) + discounts.unsqueeze(1) * support.unsqueeze(0)).clamp(v_min, v_max);
    let b = ((shifted - v_min) / delta).clamp(0.0, (atoms - 1) as f64);
    let (lower, upper) = (b.floor(), b.ceil());
    // A whole b has l = u: both shares below would be 0; its mass goes to l.
    let whole = lower.eq_tensor(&upper).to_kind(Kind::Float);
    let to_lower = next_probs * (&upper - &b + whole);
    let to_upper = next_probs * (&b - &lower);
    let rows = next_probs.size()[0];
    let offsets = (Tensor::arange(rows, (Kind::Int64, next_probs.device())) * atoms).unsqueeze(1);
    let flat = |index: &Tensor| (index.to_kind(Kind::Int64) + &offsets).view([-1]);
    let m = Tensor::zeros([rows * atoms], (Kind::Float, next_probs.device()));
    let m = m.index_add(0, &flat(&lower), &to_lower.view([-1]));
    m.index_add(0, &flat(&upper), &to_upper.view([-1]))
        .view([rows, atoms])
}

/// − Σ_i m_i log p_i per row: `target` and `log_probs` `[B, N]` → `[B]`.
pub fn cross_entropy(target: &Tensor, log_probs: &Tensor) -> Tensor {
    -(target * log_probs).sum_dim_intlist(1, false, Kind::Float)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(t: &Tensor) -> Vec<Vec<f32>> {
        let n = t.size()[1];
        Vec::<f32>::try_from(t.reshape([-1]))
            .unwrap_or_default()
            .chunks(n as usize)
            .map(<[f32]>::to_vec)
            .collect()
    }

    #[test]
    fn projection_splits_mass_between_neighbouring_atoms() {
        // Atoms 0, 1, 2, 3, 4.
        let support = Tensor::linspace(0.0, 4.0, 5, (Kind::Float, tch::Device::Cpu));
        let probs = Tensor::from_slice(&[
            0.0f32, 0.0, 1.0, 0.0, 0.0, // all on z = 2
            0.0, 0.0, 1.0, 0.0, 0.0, //
            0.5, 0.0, 0.0, 0.0, 0.5, // half on 0, half on 4
            0.2, 0.2, 0.2, 0.2, 0.2, //
        ])
        .view([4, 5]);
        let rewards = Tensor::from_slice(&[0.5f32, 3.0, -1.0, 1.25]);
        let discounts = Tensor::from_slice(&[1.0f32, 1.0, 0.5, 0.0]);
        let m = rows(&project(&probs, &rewards, &discounts, &support));
        // Row 0: 2 → 2.5: half on 2, half on 3.
        assert_eq!(m[0], vec![0.0, 0.0, 0.5, 0.5, 0.0]);
        // Row 1: 2 → 5, past v_max: clamped onto atom 4.
        assert_eq!(m[1], vec![0.0, 0.0, 0.0, 0.0, 1.0]);
        // Row 2: 0 → −1 (below v_min, onto 0) and 4 → 1 (whole: all on atom 1).
        assert_eq!(m[2], vec![0.5, 0.5, 0.0, 0.0, 0.0]);
        // Row 3, terminated (d = 0): every atom → 1.25: 0.75 on 1, 0.25 on 2.
        assert_eq!(m[3], vec![0.0, 0.75, 0.25, 0.0, 0.0]);
        for row in &m {
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn the_cross_entropy_is_lowest_at_the_target() {
        let target = Tensor::from_slice(&[0.25f32, 0.75]).view([1, 2]);
        let at = cross_entropy(&target, &target.log()).double_value(&[0]);
        let off =
            cross_entropy(&target, &Tensor::from_slice(&[0.5f32, 0.5]).view([1, 2]).log()).double_value(&[0]);
        assert!(at < off);
        assert!((at - -(0.25f64 * 0.25f64.ln() + 0.75 * 0.75f64.ln())).abs() < 1e-6);
    }
}
