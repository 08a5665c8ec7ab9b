//! The keys of the DQN extensions that Rainbow combines (Hessel et al.
//! 2018), each off by default and each with its paper's default value:
//! dueling heads, prioritised replay, n-step returns, noisy nets and the
//! C51 distribution. `algo = "rainbow"` turns them all on (`PRESET`);
//! any of them set in a file or with `--set` wins over the preset.

use serde::{Deserialize, Serialize};

use super::check::{self, Invalid};
use super::common::CommonKeys;

/// How the replay buffer picks a minibatch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayKind {
    /// Every stored transition equally likely.
    Uniform,
    /// In proportion to its last TD error (Schaul et al. 2016), with
    /// importance weights correcting the loss.
    Prioritized,
}

/// The keys of the DQN extensions (network learners only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RainbowKeys {
    /// Dueling heads: Q = V(s) + A(s, a) − mean_a A(s, a) (Wang et al. 2016).
    pub dueling: bool,
    /// `uniform` or `prioritized` (proportional prioritised replay).
    pub replay: ReplayKind,
    /// Prioritised replay: how much the TD error counts, P(i) ∝ p_iᵅ (Schaul et al.: 0.6).
    pub priority_alpha: f64,
    /// Prioritised replay: the importance-weight exponent β at the start,
    /// annealed linearly to 1 over `total_timesteps` (Schaul et al.: 0.4).
    pub priority_beta: f64,
    /// Prioritised replay: p_i = |δ_i| + this, so that every transition can be drawn.
    pub priority_eps: f64,
    /// Steps summed into one return before bootstrapping (1: the one-step
    /// target; Rainbow: 3).
    pub n_step: usize,
    /// Factorised Gaussian noisy linear layers (Fortunato et al. 2018) in
    /// place of ε-greedy exploration: ε is then 0 unless set with `--set`
    /// or in the same file.
    pub noisy: bool,
    /// Noisy layers: σ₀, each σ starting at σ₀/√fan_in (Fortunato et al.: 0.5).
    pub noisy_sigma: f64,
    /// C51 (Bellemare et al. 2017): a distribution over `n_atoms` returns
    /// per action, trained with the cross-entropy to the projected target
    /// (which takes the place of `loss`, then unused).
    pub distributional: bool,
    /// C51: atoms of the support (51 in the paper).
    pub n_atoms: usize,
    /// C51: the lowest return of the support. A bound not given comes from
    /// the env's reward range, γ and the rewards an agent step sums
    /// (CartPole: [0, 1/(1 − γ)]; cartpole-pixels, 4 env steps an agent
    /// step: [0, 4/(1 − γ)]).
    pub v_min: f64,
    /// C51: the highest return of the support.
    pub v_max: f64,
}

impl Default for RainbowKeys {
    fn default() -> Self {
        Self {
            dueling: false,
            replay: ReplayKind::Uniform,
            priority_alpha: 0.6,
            priority_beta: 0.4,
            priority_eps: 1e-6,
            n_step: 1,
            noisy: false,
            noisy_sigma: 0.5,
            distributional: false,
            n_atoms: 51,
            v_min: -10.0,
            v_max: 10.0,
        }
    }
}

/// What `algo = "rainbow"` sets where the file and `--set` do not: every
/// component on, with the Rainbow paper's values (α 0.5 there, against
/// Schaul et al.'s 0.6; 3-step returns).
pub const PRESET: &[(&str, &str)] = &[
    ("dueling", "true"),
    ("replay", "\"prioritized\""),
    ("priority_alpha", "0.5"),
    ("n_step", "3"),
    ("noisy", "true"),
    ("distributional", "true"),
];

impl RainbowKeys {
    /// These keys mean something only to the replay learners (PQN keeps
    /// no replay and no target network).
    pub fn applies(common: &CommonKeys) -> Result<(), Invalid> {
        if common.algo == super::Algo::Pqn || common.algo.is_tabular() {
            return Err(Invalid::Inapplicable(format!(
                "applies to dqn, ddqn and rainbow, not algo = '{}'",
                common.algo
            )));
        }
        Ok(())
    }

    /// Whether any extension is on (a group then trains its seeds one by one).
    pub fn any(&self) -> bool {
        self.dueling || self.prioritized() || self.n_step > 1 || self.noisy || self.distributional
    }

    pub fn prioritized(&self) -> bool {
        self.replay == ReplayKind::Prioritized
    }

    /// The keys of this group that the run does not use, each with the
    /// switch it needs.
    pub fn unused(&self) -> Vec<(&'static str, &'static str)> {
        let mut out = Vec::new();
        if !self.prioritized() {
            for key in ["priority_alpha", "priority_beta", "priority_eps"] {
                out.push((key, "replay = 'prioritized'"));
            }
        }
        if !self.noisy {
            out.push(("noisy_sigma", "noisy = true"));
        }
        if !self.distributional {
            for key in ["n_atoms", "v_min", "v_max"] {
                out.push((key, "distributional = true"));
            }
        }
        out
    }

    /// The names of the extensions that are on, for messages: `dueling, n_step = 3`.
    pub fn describe(&self) -> String {
        let mut on = Vec::new();
        if self.dueling {
            on.push("dueling".to_string());
        }
        if self.prioritized() {
            on.push("replay = 'prioritized'".to_string());
        }
        if self.n_step > 1 {
            on.push(format!("n_step = {}", self.n_step));
        }
        if self.noisy {
            on.push("noisy".to_string());
        }
        if self.distributional {
            on.push("distributional".to_string());
        }
        on.join(", ")
    }

    pub fn validate(&self) -> Result<(), Invalid> {
        check::within("priority_alpha", self.priority_alpha, 0.0, 1.0)?;
        check::within("priority_beta", self.priority_beta, 0.0, 1.0)?;
        check::above_zero("priority_eps", self.priority_eps)?;
        check::count("n_step", self.n_step as u64, 1, 100)?;
        check::above_zero("noisy_sigma", self.noisy_sigma)?;
        // σ₀ scales the noise every noisy layer adds to its weights: past
        // a few hundred the noise, not the weights, is the network.
        check::within("noisy_sigma", self.noisy_sigma, 0.0, 100.0)?;
        check::count("n_atoms", self.n_atoms as u64, 2, 1001)?;
        // The support's atoms and the projected target are f32, and so is
        // each return: bounds past 1e9 leave no precision between atoms.
        check::within("v_min", self.v_min, -1e9, 1e9)?;
        check::within("v_max", self.v_max, -1e9, 1e9)?;
        if self.v_min >= self.v_max {
            return Err(Invalid::Rule(format!(
                "v_min = {} must be below v_max = {}: they bound C51's support",
                check::short(self.v_min),
                check::short(self.v_max)
            )));
        }
        Ok(())
    }
}
