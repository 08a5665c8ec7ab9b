//! DQN and Double DQN: the agent that owns the online and target
//! Q-networks and their optimiser, and one update (target y, the gradient
//! of loss(Q(s, a), y), the optimiser's step) through one of two paths,
//! chosen once when the agent is built and named in the run's first line
//! and its `eval.json` ([`UpdatePath`]):
//!
//! - **direct** (`agent::direct`): a plain MLP on the CPU, or MinAtar's
//!   net (one conv layer, `agent::conv`, in front of a plain MLP), the
//!   gradient written out on the agent's own buffers with no libtorch call;
//! - **autograd**: anything else (the frame nets' conv stacks, dueling,
//!   noisy or C51 heads, a GPU), the loss recorded and differentiated by
//!   libtorch.
//!
//! `update = "auto"` (the default) takes direct where it can run; `direct`
//! is refused in one line where it cannot, `autograd` forces the general
//! path. The mathematics (targets, losses, Polyak) are the pure functions
//! of `agent::td`, shared by both paths, which agree
//! to float tolerance (tests below). A C51 head learns by the
//! cross-entropy to its projected target (`agent::distributional`). Noisy
//! layers draw new noise for every update (online and target nets apart)
//! and for every acting step; within an update the online net's one draw
//! serves both Q(s, a) and Double DQN's choice of a′ (the NoisyNet paper
//! draws a third sample for the latter).

use std::collections::HashMap;

use tch::{Kind, Tensor, nn};

use crate::agent::direct::DirectUpdate;
use crate::agent::distributional;
use crate::agent::td::{self, Target, polyak_update, row_discounts, weighted_td_loss};
use crate::checkpoint;
use crate::config::{Config, Loss, UpdateChoice};
use crate::error::{Error, Result};
use crate::model::layered::LayeredNet;
use crate::model::{InitRng, NoiseRng, QNetwork};
use crate::optim::Optimizer;
use crate::replay::Batch;

/// How an update computes its gradient: chosen once, in [`DqnAgent::new`].
pub enum UpdatePath {
    /// A plain MLP on the CPU, no libtorch call (`agent::direct`).
    Direct(Box<DirectUpdate>),
    /// libtorch's autograd, for any network on any device.
    Autograd,
}

/// Why the direct path cannot run `cfg`'s network, judged from the config
/// alone (`None`: it can, given a BLAS).
pub fn direct_unavailable(cfg: &Config, device: tch::Device) -> Option<String> {
    let r = &cfg.rainbow;
    let pqn = cfg.common.algo == crate::config::Algo::Pqn;
    // MinAtar's net (one conv layer) has a direct path for DQN
    // (`agent::conv`); the frame nets' conv stacks and PQN's conv nets have not.
    let direct_conv = cfg.dqn.network == crate::config::Network::Minatar && !pqn;
    let why = if cfg.dqn.network.is_conv() && !direct_conv {
        format!("a {} conv net", cfg.dqn.network.name())
    } else if r.distributional {
        "a C51 head".to_string()
    } else if r.noisy {
        "noisy layers".to_string()
    } else if r.dueling {
        "dueling heads".to_string()
    } else if cfg.dqn.layer_norm && !pqn {
        // PQN's direct path (`agent::norm_mlp`) has the norms; DQN's has not.
        "layer_norm".to_string()
    } else if device != tch::Device::Cpu {
        format!("device {device:?}")
    } else {
        return None;
    };
    Some(why)
}

/// The path `cfg.dqn.update` asks for on `device`, decided from the
/// config alone, so that a run can name it before it builds anything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Plan {
    Direct,
    /// Autograd, and why (the network's kind, or the key that forced it).
    Autograd(String),
}

impl std::fmt::Display for Plan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Plan::Direct => f.write_str("direct"),
            Plan::Autograd(why) => write!(f, "autograd ({why})"),
        }
    }
}

/// The plan for `cfg` on `device`; `update = "direct"` where the direct
/// path cannot run is refused in one line.
pub fn plan(cfg: &Config, device: tch::Device) -> Result<Plan> {
    let unavailable = direct_unavailable(cfg, device).or_else(|| {
        crate::agent::blas::Blas::find()
            .is_none()
            .then(|| "no BLAS in libtorch to call directly".to_string())
    });
    Ok(match (cfg.dqn.update, unavailable) {
        (UpdateChoice::Autograd, _) => Plan::Autograd("update = \"autograd\"".to_string()),
        (UpdateChoice::Auto | UpdateChoice::Direct, None) => Plan::Direct,
        (UpdateChoice::Auto, Some(why)) => Plan::Autograd(why),
        (UpdateChoice::Direct, Some(why)) => {
            return Err(Error::Input(format!(
                "update = \"direct\" runs a plain MLP or MinAtar's net on the CPU, and this run has {why}; allowed here: auto, autograd"
            )));
        }
    })
}

/// The path `plan` chose, built on the agent's networks and optimiser.
fn build_path(
    cfg: &Config,
    plan: &Plan,
    online: &QNetwork,
    target: &QNetwork,
    optimizer: &Optimizer,
) -> Result<UpdatePath> {
    match plan {
        Plan::Autograd(_) => Ok(UpdatePath::Autograd),
        Plan::Direct => {
            let grad_of = |name: &str| optimizer.grad_of(name);
            let batch = cfg.dqn.batch_size;
            let direct = if let (Some(o), Some(t)) = (online.as_mlp(), target.as_mlp()) {
                DirectUpdate::new(o, t, batch, grad_of)?
            } else if let (Some(o), Some(t)) = (
                online.as_layered().and_then(LayeredNet::as_plain_conv),
                target.as_layered().and_then(LayeredNet::as_plain_conv),
            ) {
                DirectUpdate::conv(&o, &t, batch, grad_of)?
            } else {
                return Err(Error::Failed(
                    "the direct update was planned for a network that is neither a plain MLP nor one conv layer and a plain MLP".into(),
                ));
            };
            Ok(UpdatePath::Direct(Box::new(direct)))
        }
    }
}

/// What one gradient step saw, before the step: Q(s, a) and the targets
/// (or, for C51, each row's cross-entropy). The logged scalars are computed
/// from them only when asked for, so a step that is not logged pays
/// nothing for them.
pub struct UpdateStats {
    q: Tensor,
    seen: Seen,
    weights: Option<Tensor>,
}

enum Seen {
    Scalar { target: Tensor, loss: Loss },
    Distributional { cross_entropy: Tensor },
}

impl UpdateStats {
    /// What a step on Q(s, a) = `q` towards `target` under `loss` saw.
    pub fn new(q: Tensor, target: Tensor, loss: Loss) -> Self {
        Self {
            q,
            seen: Seen::Scalar { target, loss },
            weights: None,
        }
    }

    /// With the batch's importance weights (prioritised replay).
    fn weighted(mut self, weights: Option<&Tensor>) -> Self {
        self.weights = weights.map(Tensor::shallow_clone);
        self
    }

    /// The batch's mean TD loss (C51: the mean cross-entropy), unweighted.
    pub fn td_loss(&self) -> f64 {
        match &self.seen {
            Seen::Scalar { target, loss } => td::td_loss(*loss, &self.q, target).double_value(&[]),
            Seen::Distributional { cross_entropy } => cross_entropy.mean(Kind::Float).double_value(&[]),
        }
    }

    /// The batch's mean Q(s, a).
    pub fn q_mean(&self) -> f64 {
        self.q.mean(Kind::Float).double_value(&[])
    }

    /// Each row's error, the priority it goes back into the replay with:
    /// |Q(s, a) − y|, or C51's cross-entropy (as Rainbow).
    pub fn errors(&self) -> Result<Vec<f32>> {
        let e = match &self.seen {
            Seen::Scalar { target, .. } => (&self.q - target).abs(),
            Seen::Distributional { cross_entropy } => cross_entropy.shallow_clone(),
        };
        Vec::<f32>::try_from(e.to_device(tch::Device::Cpu).to_kind(Kind::Float))
            .map_err(|e| Error::Failed(format!("the update's errors could not be read back: {e}")))
    }

    /// The batch's mean importance weight (prioritised replay only).
    pub fn mean_weight(&self) -> Option<f64> {
        self.weights
            .as_ref()
            .map(|w| w.mean(Kind::Float).double_value(&[]))
    }
}

/// The online and target Q-networks with their optimiser.
pub struct DqnAgent {
    pub online: QNetwork,
    pub target: QNetwork,
    optimizer: Optimizer,
    path: UpdatePath,
    /// The path's name, as the run's first line and `eval.json` show it.
    path_name: String,
    /// (online, target) variables paired by name, for the target sync.
    pairs: Vec<(Tensor, Tensor)>,
    rule: Target,
    gamma: f64,
    loss: Loss,
    max_grad_norm: f64,
    /// The noisy layers' noise (unused without them).
    noise: NoiseRng,
    noisy: bool,
}

impl DqnAgent {
    /// Fresh networks (the online net drawn from `rng`, the target a copy
    /// of it) and optimiser, on `device`, with the update path
    /// `cfg.dqn.update` asks for (refused in one line where it cannot run).
    pub fn new(
        cfg: &Config,
        obs_dim: usize,
        n_actions: usize,
        device: tch::Device,
        rng: &mut InitRng,
    ) -> Result<Self> {
        let online = QNetwork::from_config(cfg, obs_dim, n_actions, device, rng)?;
        let mut target = QNetwork::from_config(cfg, obs_dim, n_actions, device, rng)?;
        target.vs.copy(&online.vs)?;
        target.vs.freeze();
        let optimizer = Optimizer::new(
            cfg.dqn.optimizer,
            cfg.common.learning_rate,
            online.vs.variables().into_iter().collect(),
        )
        .with_adam_eps(cfg.dqn.adam_eps)
        .with_rms(cfg.dqn.rms());
        let pairs = pair_by_name(&online.vs, &target.vs);
        let plan = plan(cfg, device)?;
        let path = build_path(cfg, &plan, &online, &target, &optimizer)?;
        let path_name = plan.to_string();
        Ok(Self {
            online,
            target,
            optimizer,
            path,
            path_name,
            pairs,
            rule: Target::of(cfg.common.algo),
            gamma: cfg.common.gamma,
            loss: cfg.dqn.loss,
            max_grad_norm: cfg.dqn.max_grad_norm,
            noise: NoiseRng::new(cfg.common.seed),
            noisy: cfg.rainbow.noisy,
        })
    }

    /// The online net's greedy action for one observation: on the direct
    /// path from that path's own buffers (no libtorch call), else through
    /// the network (`QNetwork::greedy_action`).
    pub fn greedy_action(&mut self, obs: &[f32]) -> Result<usize> {
        match &mut self.path {
            UpdatePath::Direct(direct) => direct.greedy_action(obs),
            UpdatePath::Autograd => Ok(self.online.greedy_action(obs)),
        }
    }

    /// The greedy action of each of `n` observations (`rows`, one after
    /// another) into `actions`, from one forward of all of them (the
    /// direct path's buffers, else the network).
    pub fn greedy_actions(&mut self, rows: &[f32], n: usize, actions: &mut Vec<usize>) -> Result<()> {
        match &mut self.path {
            UpdatePath::Direct(direct) => direct.greedy_actions(rows, n, actions),
            UpdatePath::Autograd => {
                actions.clear();
                actions.extend(self.online.greedy_actions(rows, n));
                Ok(())
            }
        }
    }

    /// The update path's name: `direct`, or `autograd (why)`.
    pub fn update_path(&self) -> &str {
        &self.path_name
    }

    /// A new noise stream (a resumed run's, so that it does not replay the
    /// noise the interrupted run drew).
    pub fn reseed_noise(&mut self, seed: u64) {
        self.noise = NoiseRng::new(seed);
    }

    /// The noisy layers' generator, for an exact resume.
    pub fn noise(&self) -> &crate::model::noisy::NoiseRng {
        &self.noise
    }

    /// Continues the noise an exact resume saved.
    pub fn set_noise(&mut self, noise: crate::model::noisy::NoiseRng) {
        self.noise = noise;
    }

    /// New noise for the online net's noisy layers (before an acting step).
    pub fn resample_acting_noise(&mut self) {
        if self.noisy {
            self.online.resample_noise(&mut self.noise);
        }
    }

    /// The TD target for a batch under this agent's rule, on tensors.
    pub fn td_target(&self, batch: &Batch) -> Tensor {
        tch::no_grad(|| {
            let next_q_target = self.target.forward(&batch.next_obs);
            let next_q_online = match self.rule {
                Target::Double => Some(self.online.forward(&batch.next_obs)),
                Target::Dqn => None,
            };
            td::td_target(
                self.rule,
                &batch.rewards,
                &batch.terminated,
                batch.discounts.as_ref(),
                self.gamma,
                &next_q_target,
                next_q_online.as_ref(),
            )
        })
    }

    /// One gradient step on a batch: the target y, then Q(s, a) and the
    /// gradient of loss(Q(s, a), y) through this agent's path, then the
    /// optimiser's step.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats> {
        if self.noisy {
            self.online.resample_noise(&mut self.noise);
            self.target.resample_noise(&mut self.noise);
        }
        let stats = match &mut self.path {
            UpdatePath::Direct(direct) => {
                let (q, y) = direct.gradient(batch, self.rule, self.gamma, self.loss)?;
                UpdateStats::new(Tensor::from_slice(&q), Tensor::from_slice(&y), self.loss)
                    .weighted(batch.weights.as_ref())
            }
            UpdatePath::Autograd => {
                let device = self.online.vs.device();
                if device == tch::Device::Cpu {
                    self.autograd_gradient(batch)
                } else {
                    self.autograd_gradient(&batch.to_device(device))
                }
            }
        };
        self.optimizer.step(self.max_grad_norm);
        Ok(stats)
    }

    /// The autograd path's gradient into the optimiser's buffer: C51's
    /// cross-entropy, or the TD loss of Q(s, a) against the tensor target.
    fn autograd_gradient(&mut self, batch: &Batch) -> UpdateStats {
        if let (Some(online), Some(target)) = (self.online.as_layered(), self.target.as_layered())
            && online.atoms() > 1
        {
            let chooser = match self.rule {
                Target::Double => &self.online,
                Target::Dqn => &self.target,
            };
            return c51_gradient(online, target, chooser, batch, self.gamma, &mut self.optimizer);
        }
        let y = self.td_target(batch);
        let q = self
            .online
            .forward(&batch.obs)
            .gather(1, &batch.actions, false)
            .squeeze_dim(1);
        let loss = weighted_td_loss(self.loss, &q, &y, batch.weights.as_ref());
        self.optimizer.backward(&loss);
        UpdateStats::new(q.detach(), y, self.loss).weighted(batch.weights.as_ref())
    }

    /// Moves the target network towards the online one by `tau` (1: copy).
    pub fn sync_target(&mut self, tau: f64) {
        polyak_update(&self.pairs, tau);
    }

    /// Everything a resumed run needs: online and target weights and the
    /// optimiser's state, as named tensors.
    pub fn training_state(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (prefix, vs) in [("online", &self.online.vs), ("target", &self.target.vs)] {
            for (name, t) in vs.variables() {
                out.push((format!("{prefix}.{name}"), t));
            }
        }
        out.extend(self.optimizer.state());
        out
    }

    /// Restores what [`DqnAgent::training_state`] wrote (read from `path`);
    /// names the first missing or mis-shaped tensor.
    pub fn load_training_state(
        &mut self,
        named: &HashMap<String, Tensor>,
        path: &std::path::Path,
        network: &str,
    ) -> Result<()> {
        checkpoint::load_into(&self.online.vs, named, "online.", path, network)?;
        checkpoint::load_into(&self.target.vs, named, "target.", path, network)?;
        self.optimizer
            .load_state(named)
            .map_err(|m| Error::Input(format!("checkpoint {}: {m}", path.display())))
    }
}

/// C51's gradient into `optimizer`'s buffer: the cross-entropy of
/// log p(s, a) to the projected target, weighted per row under prioritised
/// replay, through autograd. The target is the target net's distribution at
/// a′ (picked by `chooser`'s Q: the online net under Double DQN) through
/// y = r + γ^m (1 − terminated) z.
fn c51_gradient(
    online: &LayeredNet,
    target: &LayeredNet,
    chooser: &QNetwork,
    batch: &Batch,
    gamma: f64,
    optimizer: &mut Optimizer,
) -> UpdateStats {
    let atoms = online.atoms();
    let at = |actions: &Tensor| actions.unsqueeze(2).expand([-1, 1, atoms], false);
    let projected = tch::no_grad(|| {
        let next_action = chooser.forward(&batch.next_obs).argmax(1, true);
        let next_log_probs = target.log_probs(&batch.next_obs, true);
        let next_probs = next_log_probs
            .gather(1, &at(&next_action), false)
            .squeeze_dim(1)
            .exp();
        distributional::project(
            &next_probs,
            &batch.rewards,
            &row_discounts(&batch.terminated, batch.discounts.as_ref(), gamma),
            target.support(),
        )
    });
    let chosen = online
        .log_probs(&batch.obs, true)
        .gather(1, &at(&batch.actions), false)
        .squeeze_dim(1);
    let cross_entropy = distributional::cross_entropy(&projected, &chosen);
    let loss = match &batch.weights {
        Some(w) => (&cross_entropy * w).mean(Kind::Float),
        None => cross_entropy.mean(Kind::Float),
    };
    optimizer.backward(&loss);
    let q = tch::no_grad(|| (chosen.exp() * online.support()).sum_dim_intlist(1, false, Kind::Float));
    UpdateStats {
        q,
        seen: Seen::Distributional {
            cross_entropy: cross_entropy.detach(),
        },
        weights: batch.weights.as_ref().map(Tensor::shallow_clone),
    }
}

fn pair_by_name(online: &nn::VarStore, target: &nn::VarStore) -> Vec<(Tensor, Tensor)> {
    let online = online.variables();
    let mut target: Vec<(String, Tensor)> = target.variables().into_iter().collect();
    target.sort_by(|a, b| a.0.cmp(&b.0));
    target
        .into_iter()
        .filter_map(|(name, t)| online.get(&name).map(|o| (o.shallow_clone(), t)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Algo;

    fn t1(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }
    fn t2(v: &[f32], cols: i64) -> Tensor {
        Tensor::from_slice(v).view([-1, cols])
    }

    fn agent(tau: f64) -> DqnAgent {
        let mut cfg = Config::default();
        cfg.dqn.tau = tau;
        DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent")
    }

    fn perturb(agent: &DqnAgent) {
        tch::no_grad(|| {
            for (_, mut v) in agent.online.vs.variables() {
                let _ = v.g_add_scalar_(0.25);
            }
        });
    }

    fn same_weights(a: &nn::VarStore, b: &nn::VarStore) -> bool {
        let b = b.variables();
        a.variables()
            .iter()
            .all(|(k, v)| b.get(k).is_some_and(|w| v.equal(w)))
    }

    #[test]
    fn the_target_sync_copies_with_tau_one_and_moves_a_tau_fraction_otherwise() {
        let mut hard = agent(1.0);
        perturb(&hard);
        assert!(!same_weights(&hard.online.vs, &hard.target.vs));
        hard.sync_target(1.0);
        assert!(same_weights(&hard.online.vs, &hard.target.vs));

        let mut a = agent(0.1);
        let before: Vec<(Tensor, Tensor)> = a.pairs.iter().map(|(o, t)| (o.copy(), t.copy())).collect();
        perturb(&a);
        a.sync_target(0.1);
        for ((o0, t0), (o1, t1)) in before.iter().zip(&a.pairs) {
            let want = o1 * 0.1 + t0 * 0.9;
            assert!(t1.allclose(&want, 1e-6, 1e-7, false));
            assert!(o1.allclose(&(o0 + 0.25), 1e-6, 1e-7, false));
        }
    }

    fn fixed_batch() -> Batch {
        Batch::new(
            t2(
                &[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4, 0.5, 0.0, -0.5, 1.0],
                4,
            ),
            Tensor::from_slice(&[0i64, 1, 1]).view([3, 1]),
            t1(&[1.0, -1.0, 2.0]),
            t2(&[0.0, 0.1, 0.0, -0.1, 0.2, 0.2, 0.2, 0.2, -1.0, 0.5, 0.0, 0.3], 4),
            t1(&[1.0, 0.0, 0.0]),
        )
    }

    #[test]
    fn each_network_takes_the_path_it_can_and_direct_is_refused_where_it_cannot_run() {
        let build = |set: &[&str]| {
            let overrides: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            let cfg = crate::config::load(None, &overrides).expect("config");
            DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0))
        };
        let path = |set: &[&str]| {
            build(set)
                .map(|a| a.update_path().to_string())
                .unwrap_or_default()
        };
        assert_eq!(path(&[]), "direct");
        assert_eq!(path(&["update=autograd"]), "autograd (update = \"autograd\")");
        assert_eq!(path(&["dueling=true"]), "autograd (dueling heads)");
        assert_eq!(path(&["distributional=true"]), "autograd (a C51 head)");
        assert_eq!(path(&["noisy=true"]), "autograd (noisy layers)");
        let err = build(&["dueling=true", "update=direct"])
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert_eq!(
            err,
            "update = \"direct\" runs a plain MLP or MinAtar's net on the CPU, and this run has dueling heads; allowed here: auto, autograd"
        );
    }

    /// The direct path against autograd on the same nets and batches: the
    /// same Q(s, a) and weights to 1e-4 relative after 30 updates (the two
    /// round their sums and products in other orders), and the same greedy
    /// actions, for DQN and Double DQN, both losses, clipping, n-step
    /// discounts with importance weights, 16-64-16 and 256-256 nets,
    /// batches of 64 rows and of 3; and the direct path's acting.
    #[test]
    fn the_direct_path_steps_as_autograd_does_to_float_tolerance() {
        let mut rng = InitRng::new(9);
        let mut draw =
            |shape: &[i64], scale: f64| rng.uniform_tensor(shape, scale, tch::Device::Cpu).expect("draw");
        let rows = 64;
        let mut big = Batch::new(
            draw(&[rows, 4], 1.0),
            draw(&[rows, 1], 1.0).ge(0.0).to_kind(Kind::Int64),
            draw(&[rows], 1.0),
            draw(&[rows, 4], 1.0),
            draw(&[rows], 1.0).ge(0.6).to_kind(Kind::Float),
        );
        let probe = draw(&[256, 4], 2.0);
        let discounts = draw(&[rows], 0.2) + 0.8;
        let weights = draw(&[rows], 0.5) + 0.5;
        for (algo, loss, max_grad_norm, hidden, extras) in [
            (Algo::Ddqn, Loss::Mse, 0.0, vec![16, 64, 16], false),
            (Algo::Dqn, Loss::Huber, 0.5, vec![16, 64, 16], false),
            (Algo::Ddqn, Loss::Huber, 10.0, vec![256, 256], false),
            (Algo::Ddqn, Loss::Mse, 0.0, vec![64], true),
        ] {
            let mut cfg = Config::default();
            (cfg.common.algo, cfg.common.learning_rate) = (algo, 1e-3);
            (cfg.dqn.loss, cfg.dqn.max_grad_norm, cfg.dqn.hidden) = (loss, max_grad_norm, hidden.clone());
            let mut build = |update| {
                cfg.dqn.update = update;
                DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent")
            };
            let (mut direct, mut autograd) = (build(UpdateChoice::Auto), build(UpdateChoice::Autograd));
            assert_eq!(direct.update_path(), "direct", "a plain MLP on the CPU");
            let mut small = fixed_batch();
            (big.discounts, big.weights) = match extras {
                true => (Some(discounts.shallow_clone()), Some(weights.shallow_clone())),
                false => (None, None),
            };
            if extras {
                small.discounts = Some(t1(&[0.99, 0.5, 0.970299]));
                small.weights = Some(t1(&[0.3, 1.0, 0.7]));
            }
            for i in 0..30 {
                let batch = if i % 3 == 2 { &small } else { &big };
                let (a, b) = (
                    direct.update(batch).expect("direct"),
                    autograd.update(batch).expect("autograd"),
                );
                assert!(
                    a.q.allclose(&b.q, 1e-4, 1e-5, false),
                    "{algo:?} {hidden:?}: Q(s, a) at update {i}"
                );
                assert!((a.td_loss() - b.td_loss()).abs() <= 1e-4 * (1.0 + b.td_loss().abs()));
                direct.sync_target(0.5);
                autograd.sync_target(0.5);
            }
            let theirs = autograd.online.vs.variables();
            for (name, ours) in direct.online.vs.variables() {
                assert!(
                    ours.allclose(&theirs[&name], 1e-4, 1e-5, false),
                    "{algo:?} {hidden:?} {name}"
                );
            }
            let greedy = |a: &DqnAgent| a.online.forward(&probe).argmax(1, false);
            assert!(
                greedy(&direct).equal(&greedy(&autograd)),
                "{algo:?} {hidden:?}: greedy actions"
            );
            // Acting one observation at a time on the direct path's own
            // buffers chooses as the network does, on the updated weights.
            let expected = Vec::<i64>::try_from(greedy(&autograd)).expect("i64s");
            let observations = Vec::<f32>::try_from(probe.reshape([-1])).expect("f32s");
            let acted: Vec<i64> = observations
                .chunks(4)
                .map(|obs| direct.greedy_action(obs).expect("act") as i64)
                .collect();
            assert_eq!(acted, expected, "{algo:?} {hidden:?}: acting");
            assert!(
                direct.greedy_action(&[0.0; 3]).is_err(),
                "an observation of the wrong width"
            );
        }
    }

    /// MinAtar's net on the direct path (`agent::conv`) against autograd:
    /// the same Q(s, a) and weights to 1e-4 relative after 20 updates on
    /// 0/1 planes (f32s, and bytes as the frame replay stores them), for DQN
    /// and Double DQN under centred RMSProp, batches of 32 and of 3; the
    /// same greedy actions, one observation at a time and
    /// several at once. The frame nets and PQN's MinAtar net stay on autograd.
    /// The direct path acts on the weights where it found them when it was
    /// built; a weight re-seated behind its back (`set_data`, which nothing
    /// calls once the path is built) makes the next update an error, not a
    /// step that acting would never see, and acting keeps the kept values.
    #[test]
    fn a_weight_moved_behind_the_direct_path_is_refused() {
        let mut cfg = Config::default();
        cfg.common.algo = Algo::Ddqn;
        let mut agent = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent");
        assert_eq!(agent.update_path(), "direct");
        let batch = fixed_batch();
        agent.update(&batch).expect("an update");
        let obs = [0.1f32, -0.2, 0.3, 0.4];
        let acted = agent.greedy_action(&obs).expect("act");
        let mut vars = agent.online.vs.variables();
        let weight = vars.values_mut().next().expect("a parameter");
        let moved = weight.copy();
        tch::no_grad(|| weight.set_data(&moved));
        let Err(err) = agent.update(&batch) else {
            panic!("an update on moved weights");
        };
        assert!(
            err.to_string().contains("moved since the path was built"),
            "{err}"
        );
        assert_eq!(agent.greedy_action(&obs).expect("act"), acted);
    }

    #[test]
    fn minatars_net_steps_on_the_direct_path_as_autograd_does() {
        let mut rng = InitRng::new(4);
        let (channels, n) = (4i64, 6i64);
        let width = channels * 100;
        let mut planes = |rows: i64| {
            rng.uniform_tensor(&[rows, width], 1.0, tch::Device::Cpu)
                .expect("draw")
                .ge(0.6)
                .to_kind(Kind::Float)
        };
        let batch = |rows: i64, planes: &mut dyn FnMut(i64) -> Tensor| {
            let actions: Vec<i64> = (0..rows).map(|i| (i * 7 + 3) % n).collect();
            let rewards: Vec<f32> = (0..rows).map(|i| (i % 3) as f32 - 0.5).collect();
            let terminated: Vec<f32> = (0..rows).map(|i| f32::from(i % 5 == 0)).collect();
            Batch::new(
                planes(rows),
                Tensor::from_slice(&actions).view([rows, 1]),
                Tensor::from_slice(&rewards),
                planes(rows),
                Tensor::from_slice(&terminated),
            )
        };
        let (big, small) = (batch(32, &mut planes), batch(3, &mut planes));
        // As the frame replay hands MinAtar's planes out: bytes.
        let bytes = Batch::new(
            big.obs.to_kind(Kind::Uint8),
            big.actions.shallow_clone(),
            big.rewards.shallow_clone(),
            big.next_obs.to_kind(Kind::Uint8),
            big.terminated.shallow_clone(),
        );
        let probe = planes(40);
        for (algo, loss) in [("dqn", "huber"), ("ddqn", "mse")] {
            let build = |update: &str| {
                let set = [
                    "env=\"minatar-breakout-full\"".to_string(),
                    format!("algo=\"{algo}\""),
                    format!("loss=\"{loss}\""),
                    format!("update=\"{update}\""),
                    "learning_rate=0.001".to_string(),
                    "network=\"minatar\"".to_string(),
                    "optimizer=\"rmsprop\"".to_string(),
                    "rmsprop_centered=true".to_string(),
                    "rmsprop_eps=0.01".to_string(),
                ];
                let cfg = crate::config::load(None, &set).expect("config");
                assert_eq!(cfg.dqn.network, crate::config::Network::Minatar);
                DqnAgent::new(
                    &cfg,
                    width as usize,
                    n as usize,
                    tch::Device::Cpu,
                    &mut InitRng::new(3),
                )
                .expect("agent")
            };
            let (mut direct, mut autograd) = (build("auto"), build("autograd"));
            assert_eq!(direct.update_path(), "direct", "MinAtar's net on the CPU");
            for i in 0..20 {
                let b = match i % 4 {
                    3 => &small,
                    1 => &bytes,
                    _ => &big,
                };
                let (x, y) = (
                    direct.update(b).expect("direct"),
                    autograd.update(b).expect("autograd"),
                );
                assert!(
                    x.q.allclose(&y.q, 1e-4, 1e-5, false),
                    "{algo}: Q(s, a) at update {i}"
                );
                if i % 5 == 4 {
                    direct.sync_target(1.0);
                    autograd.sync_target(1.0);
                }
            }
            let theirs = autograd.online.vs.variables();
            for (name, ours) in direct.online.vs.variables() {
                assert!(ours.allclose(&theirs[&name], 1e-4, 1e-5, false), "{algo}: {name}");
            }
            let expected =
                Vec::<i64>::try_from(autograd.online.forward(&probe).argmax(1, false)).expect("i64s");
            let rows = Vec::<f32>::try_from(probe.reshape([-1])).expect("f32s");
            let one_by_one: Vec<i64> = rows
                .chunks(width as usize)
                .map(|obs| direct.greedy_action(obs).expect("act") as i64)
                .collect();
            assert_eq!(one_by_one, expected, "{algo}: acting on one observation");
            let mut together = Vec::new();
            direct.greedy_actions(&rows, 40, &mut together).expect("act");
            assert_eq!(
                together.iter().map(|&a| a as i64).collect::<Vec<_>>(),
                expected,
                "{algo}: acting on 40"
            );
            assert!(
                direct.greedy_action(&rows[..10]).is_err(),
                "an observation of the wrong width"
            );
        }
        for set in [
            &["env=\"cartpole-pixels\"", "network=\"nature\""][..],
            &["env=\"minatar-breakout\"", "network=\"minatar\"", "algo=\"pqn\""],
        ] {
            let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
            let cfg = crate::config::load(None, &set).expect("config");
            assert!(
                matches!(plan(&cfg, tch::Device::Cpu), Ok(Plan::Autograd(_))),
                "{set:?}"
            );
        }
    }

    /// Bits are a promise only for one path on one machine: two agents
    /// built alike and fed alike end with the same weights, on each path.
    #[test]
    fn one_path_twice_gives_the_same_bits() {
        for update in [UpdateChoice::Auto, UpdateChoice::Autograd] {
            let mut cfg = Config::default();
            cfg.dqn.update = update;
            let build = || DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent");
            let (mut a, mut b) = (build(), build());
            for _ in 0..10 {
                a.update(&fixed_batch()).expect("update");
                b.update(&fixed_batch()).expect("update");
            }
            assert!(same_weights(&a.online.vs, &b.online.vs), "{update:?}");
        }
    }

    #[test]
    fn a_gradient_step_lowers_the_loss_on_a_fixed_batch() {
        for update in [UpdateChoice::Auto, UpdateChoice::Autograd] {
            let mut cfg = Config::default();
            (cfg.common.learning_rate, cfg.dqn.update) = (1e-2, update);
            let mut a = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("agent");
            let batch = Batch::new(
                t2(&[0.1, 0.2, 0.3, 0.4, -0.1, -0.2, -0.3, -0.4], 4),
                Tensor::from_slice(&[0i64, 1]).view([2, 1]),
                t1(&[1.0, -1.0]),
                t2(&[0.0; 8], 4),
                t1(&[1.0, 1.0]),
            );
            let first = a.update(&batch).expect("update").td_loss();
            let mut last = first;
            for _ in 0..50 {
                last = a.update(&batch).expect("update").td_loss();
            }
            assert!(last < first * 0.1, "{update:?}: loss {first} -> {last}");
        }
    }

    #[test]
    fn c51_noisy_and_dueling_agents_lower_their_loss_on_a_fixed_batch() {
        for set in [
            &["distributional=true"][..],
            &["noisy=true"],
            &["dueling=true"],
            &["algo=rainbow", "replay=uniform", "n_step=1"],
        ] {
            let overrides: Vec<String> = set
                .iter()
                .map(|s| s.to_string())
                .chain(["learning_rate=0.01".to_string()])
                .collect();
            let cfg = crate::config::load(None, &overrides).expect("config");
            let mut a = DqnAgent::new(&cfg, 4, 2, tch::Device::Cpu, &mut InitRng::new(3)).expect("agent");
            // Every row terminated: fixed targets (a C51 target then sits on at
            // most two atoms, so the cross-entropy can fall towards 0).
            let mut batch = fixed_batch();
            batch.terminated = t1(&[1.0, 1.0, 1.0]);
            batch.weights = Some(Tensor::from_slice(&[1.0f32, 0.5, 0.25]));
            let first = a.update(&batch).expect("update");
            assert_eq!(first.errors().map(|e| e.len()).ok(), Some(3));
            assert_eq!(first.mean_weight(), Some((1.75f64 / 3.0) as f32 as f64));
            let mut last = first.td_loss();
            for _ in 0..100 {
                last = a.update(&batch).expect("update").td_loss();
            }
            assert!(
                last < first.td_loss() * 0.5,
                "{set:?}: loss {} -> {last}",
                first.td_loss()
            );
        }
    }
}
