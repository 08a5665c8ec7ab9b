//! Tabular Q-learning and SARSA over discretised observations: the course's
//! "code and algorithm fixed, tune bins and reward" learner, at millions of
//! steps per second.
//!
//! ```text
//! Q-learning:  Q(s,a) ← Q(s,a) + α [r' + γ (1 − terminated) max_a' Q(s',a') − Q(s,a)]
//! SARSA:       Q(s,a) ← Q(s,a) + α [r' + γ (1 − terminated) Q(s',a')        − Q(s,a)]
//! r' = r + F(s, s')   (potential-based shaping; the returns reported are Σ r)
//! ```
//!
//! A time-limit cut is not terminal: its target still bootstraps from s'.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::config::{Algo, Config};
use crate::env::discretize::Discretizer;
use crate::env::{self, Env};
use crate::error::{Error, Result};
use crate::schedule;
use crate::shaping::Shaper;

/// Q-values, one row of `n_actions` per discrete state.
#[derive(Debug, Clone, PartialEq)]
pub struct QTable {
    pub n_states: usize,
    pub n_actions: usize,
    pub values: Vec<f64>,
}

impl QTable {
    pub fn new(n_states: usize, n_actions: usize, init: f64) -> Self {
        Self {
            n_states,
            n_actions,
            values: vec![init; n_states * n_actions],
        }
    }

    pub fn row(&self, s: usize) -> &[f64] {
        &self.values[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The first action with the largest value.
    pub fn greedy(&self, s: usize) -> usize {
        let row = self.row(s);
        (1..row.len()).fold(0, |best, a| if row[a] > row[best] { a } else { best })
    }

    /// Saves the table as a `[n_states, n_actions]` f64 tensor named `q_table`.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let t = tch::Tensor::from_slice(&self.values).view([self.n_states as i64, self.n_actions as i64]);
        crate::checkpoint::save_named(&[("q_table".to_string(), t)], path)
    }

    /// Loads a table saved by [`QTable::save`], checking its shape.
    pub fn load(path: &std::path::Path, n_states: usize, n_actions: usize) -> Result<Self> {
        let named = crate::checkpoint::load_named(path)?;
        let bad = |m: String| Error::Input(format!("checkpoint {}: {m}", path.display()));
        let t = named
            .get("q_table")
            .ok_or_else(|| bad("no tensor 'q_table' (not a tabular run?)".into()))?;
        let want = vec![n_states as i64, n_actions as i64];
        if t.size() != want {
            return Err(bad(format!(
                "'q_table' has shape {:?}, but the config's bins need {want:?}",
                t.size()
            )));
        }
        let values = Vec::<f64>::try_from(t.flatten(0, -1)).map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            n_states,
            n_actions,
            values,
        })
    }
}

/// One finished episode, as the training loop sees it.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeEnd {
    /// 1-based episode number.
    pub episode: u64,
    pub step: u64,
    /// Unshaped return.
    pub episodic_return: f64,
    pub length: u64,
    pub epsilon: f64,
}

/// What the per-episode callback tells the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// A finished tabular run.
pub struct TabularRun {
    pub table: QTable,
    pub steps: u64,
    /// Unshaped episode returns.
    pub returns: Vec<f64>,
}

/// Learns a table as `cfg` says (`cfg.common.algo` is Q-learning or SARSA), calling
/// `on_episode` after every episode; stops at `total_timesteps`,
/// `max_episodes`, or when `on_episode` says so.
pub fn train(
    cfg: &Config,
    on_episode: &mut dyn FnMut(&EpisodeEnd, &QTable) -> Result<Flow>,
) -> Result<TabularRun> {
    let disc = cfg
        .discretizer()
        .map_err(|m| Error::Input(format!("config: {m}")))?;
    let mut env = env::make(cfg.common.env, cfg.common.seed, cfg.pixel_settings())?;
    let shaper = Shaper {
        env: cfg.common.env,
        potential: cfg.common.shaping,
        scale: cfg.common.shaping_scale,
        gamma: cfg.common.gamma,
    };
    let mut rng = StdRng::seed_from_u64(cfg.common.seed);
    let n_actions = env.n_actions();
    let mut table = QTable::new(disc.n_states(), n_actions, cfg.tabular.q_init);
    let (alpha, gamma) = (cfg.common.learning_rate, cfg.common.gamma);
    let sarsa = cfg.common.algo == Algo::Sarsa;
    let shaping = shaper.potential != crate::shaping::Potential::None;
    let max_episodes = if cfg.common.max_episodes == 0 {
        u64::MAX
    } else {
        cfg.common.max_episodes
    };

    let mut returns = Vec::new();
    let mut step = 0u64;
    'episodes: while step < cfg.common.total_timesteps && (returns.len() as u64) < max_episodes {
        let episodes = returns.len() as u64;
        // ε-greedy with ε of the step the action is taken at, `taken` + 1
        // (the linear schedule moves within an episode, as DQN's does).
        let act = |table: &QTable, s: usize, taken: u64, rng: &mut StdRng| {
            if rng.random::<f64>() < schedule::epsilon(cfg, taken + 1, episodes) {
                rng.random_range(0..n_actions)
            } else {
                table.greedy(s)
            }
        };
        let mut s = disc.index(&env.reset());
        // The internal state, which the potential reads (kept only when shaping).
        let internal = |env: &dyn Env| if shaping { env.state() } else { Vec::new() };
        let mut obs_state = internal(env.as_ref());
        let mut a = act(&table, s, step, &mut rng);
        let (mut total, mut length) = (0.0, 0u64);
        loop {
            let result = env.step(a);
            step += 1;
            length += 1;
            total += result.reward;
            let s2 = disc.index(&result.obs);
            let next_state = internal(env.as_ref());
            let reward = result.reward + shaper.bonus(&obs_state, &next_state, result.terminated);
            // SARSA's target is Q(s′, a′), so it picks a′ before updating;
            // Q-learning picks its next action after the update, from the
            // table as it is then (it matters when s′ is in the same bin as s).
            let sarsa_next = sarsa.then(|| act(&table, s2, step, &mut rng));
            let bootstrap = match (result.terminated, sarsa_next) {
                (true, _) => 0.0,
                (false, Some(a2)) => table.row(s2)[a2],
                (false, None) => table.row(s2)[table.greedy(s2)],
            };
            let q = &mut table.values[s * n_actions + a];
            *q += alpha * (reward + gamma * bootstrap - *q);
            if result.done() || step >= cfg.common.total_timesteps {
                break;
            }
            a = sarsa_next.unwrap_or_else(|| act(&table, s2, step, &mut rng));
            (s, obs_state) = (s2, next_state);
        }
        // ε of the episode's last action.
        let epsilon = schedule::epsilon(cfg, step, episodes);
        returns.push(total);
        let end = EpisodeEnd {
            episode: returns.len() as u64,
            step,
            episodic_return: total,
            length,
            epsilon,
        };
        if on_episode(&end, &table)? == Flow::Stop {
            break 'episodes;
        }
    }
    Ok(TabularRun {
        table,
        steps: step,
        returns,
    })
}

/// Greedy returns of a table on `episodes` episodes of `env`.
pub fn greedy_returns(
    table: &QTable,
    disc: &Discretizer,
    env: &mut dyn Env,
    episodes: usize,
    max_steps: usize,
) -> Vec<f64> {
    let policy = |obs: &[f32]| table.greedy(disc.index(obs));
    crate::greedy::episode_returns(env, &policy, episodes, max_steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mountaincar(overrides: &[&str]) -> Config {
        let mut o = vec![
            "env=mountaincar",
            "algo=qlearning",
            "bins=[20, 20]",
            "learning_rate=0.1",
            "gamma=0.99",
            "total_timesteps=100000000",
            "epsilon_schedule=linear",
            "start_e=0.1",
            "end_e=0.0",
            "exploration_fraction=0.5",
        ];
        o.extend_from_slice(overrides);
        let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
        // Every other key at its default (an empty file).
        crate::config::load_or(None, "", &o).expect("config")
    }

    #[test]
    fn greedy_breaks_ties_towards_the_first_action() {
        let mut t = QTable::new(2, 3, 0.0);
        assert_eq!(t.greedy(0), 0);
        t.values[4] = 1.0;
        assert_eq!(t.greedy(1), 1);
    }

    #[test]
    fn the_same_seed_learns_the_same_table() {
        let cfg = mountaincar(&["max_episodes=50"]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let a = train(&cfg, &mut go).expect("runs");
        let b = train(&cfg, &mut go).expect("runs");
        assert_eq!(a.returns, b.returns);
        assert_eq!(a.table, b.table);
        assert_eq!(a.returns.len(), 50);
    }

    #[test]
    fn sarsa_and_shaping_run_and_report_unshaped_returns() {
        let cfg = mountaincar(&[
            "algo=sarsa",
            "max_episodes=20",
            "shaping=energy",
            "shaping_scale=100",
        ]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let run = train(&cfg, &mut go).expect("runs");
        // Every reported return is a whole number of −1 steps in [−200, −1].
        assert!(
            run.returns
                .iter()
                .all(|&r| (-200.0..=-1.0).contains(&r) && r.fract() == 0.0)
        );
    }

    #[test]
    fn q_learning_acts_on_the_row_it_just_updated() {
        // One bin: every state is the same row. Greedy from a zero table,
        // each −1 update makes the action just taken the worst, so the
        // next greedy pick, made after the update, is another action: three
        // steps try all three. (Picking a′ before the update repeats action 0.)
        let cfg = mountaincar(&["bins=[1, 1]", "start_e=0", "end_e=0", "total_timesteps=3"]);
        let mut go = |_: &EpisodeEnd, _: &QTable| Ok(Flow::Continue);
        let run = train(&cfg, &mut go).expect("runs");
        assert!(
            run.table.values.iter().all(|&q| q < 0.0),
            "{:?}",
            run.table.values
        );
    }

    #[test]
    fn the_linear_epsilon_moves_within_an_episode() {
        // ε from 1 to 0 over 400 steps: MountainCar's first episode (200
        // steps, never at the flag this early) ends with ε at 0.5, not at
        // the 1.0 it started with.
        let cfg = mountaincar(&[
            "total_timesteps=400",
            "exploration_fraction=1",
            "start_e=1",
            "end_e=0",
        ]);
        let mut ends = Vec::new();
        let mut record = |end: &EpisodeEnd, _: &QTable| {
            ends.push((end.length, end.epsilon));
            Ok(Flow::Continue)
        };
        train(&cfg, &mut record).expect("runs");
        assert_eq!(ends.first().copied(), Some((200, 0.5)), "{ends:?}");
    }
}
