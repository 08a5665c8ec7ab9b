//! Q-networks: an MLP from the observation to one Q-value per action.
//!
//! The builder is a plain `nn::seq()` so the architecture reads in one place;
//! layer names (`layer0`, `layer1`, …) are stable so that checkpoints and the
//! target network line up by name.

use std::cell::Cell;
use std::sync::Mutex;

use tch::nn::{self, Module};

/// libtorch's generator is process-wide; this lock keeps two threads (two
/// tests, say) from interleaving their initialisations, so a seeded build
/// draws from the generator alone.
static INIT_LOCK: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this thread holds `INIT_LOCK` (inside [`seeded`]).
    static HOLDING: Cell<bool> = const { Cell::new(false) };
}

/// Runs `build` right after `tch::manual_seed(seed)`, with no other
/// network initialisation in between, so the weights it creates depend on
/// `seed` alone.
pub fn seeded<T>(seed: u64, build: impl FnOnce() -> T) -> T {
    let _guard = INIT_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    HOLDING.with(|h| h.set(true));
    tch::manual_seed(seed as i64);
    let out = build();
    HOLDING.with(|h| h.set(false));
    out
}

/// Runs `build` under the initialisation lock unless this thread holds it already.
fn locked<T>(build: impl FnOnce() -> T) -> T {
    if HOLDING.with(|h| h.get()) {
        build()
    } else {
        let _guard = INIT_LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        build()
    }
}

/// An MLP `obs_dim → hidden[0] → … → n_actions` with ReLU between layers and
/// a linear output.
pub fn mlp(path: &nn::Path, obs_dim: i64, hidden: &[i64], n_actions: i64) -> nn::Sequential {
    let mut seq = nn::seq();
    let mut width = obs_dim;
    for (i, &h) in hidden.iter().enumerate() {
        seq = seq
            .add(nn::linear(
                path / format!("layer{i}"),
                width,
                h,
                Default::default(),
            ))
            .add_fn(|x| x.relu());
        width = h;
    }
    seq.add(nn::linear(
        path / format!("layer{}", hidden.len()),
        width,
        n_actions,
        Default::default(),
    ))
}

/// A Q-network with the variables it owns.
pub struct QNetwork {
    pub vs: nn::VarStore,
    pub net: nn::Sequential,
}

impl QNetwork {
    /// A freshly initialised MLP Q-network on the CPU.
    pub fn new(obs_dim: usize, hidden: &[i64], n_actions: usize) -> Self {
        locked(|| {
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = mlp(&vs.root(), obs_dim as i64, hidden, n_actions as i64);
            Self { vs, net }
        })
    }

    /// Q-values, shape `[batch, n_actions]`.
    pub fn forward(&self, obs: &tch::Tensor) -> tch::Tensor {
        self.net.forward(obs)
    }

    /// argmax_a Q(obs, a) for one observation.
    pub fn greedy_action(&self, obs: &[f32]) -> usize {
        tch::no_grad(|| {
            let q = self.forward(&tch::Tensor::from_slice(obs).unsqueeze(0));
            q.argmax(1, false).int64_value(&[0]) as usize
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mlp_shapes_and_parameter_count() {
        let q = QNetwork::new(4, &[16, 64, 16], 2);
        let out = q.forward(&tch::Tensor::zeros([5, 4], (tch::Kind::Float, tch::Device::Cpu)));
        assert_eq!(out.size(), vec![5, 2]);
        let params: i64 = q.vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
        assert_eq!(
            params,
            (4 * 16 + 16) + (16 * 64 + 64) + (64 * 16 + 16) + (16 * 2 + 2)
        );
    }
}
