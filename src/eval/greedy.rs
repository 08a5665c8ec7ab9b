//! Greedy episodes: run a fixed policy (no exploration) for whole episodes,
//! report the undiscounted returns (`summary` writes them to `eval.json`). Training
//! (during and after) and `trainer eval` all evaluate through here, each on
//! start states of its own (the seed offsets below).

use crate::env::Env;
use crate::env::history::{self, Event};
use crate::error::Result;
use crate::interrupt;

/// Added to the run's seed for the evaluations during training, so they
/// start from other states than training's episodes.
pub const EVAL_SEED_OFFSET: u64 = 1_000_003;
/// Added to the run's seed for the final evaluation (and `trainer eval`'s
/// default), so it sees start states neither training nor its evaluations saw.
pub const FINAL_EVAL_SEED_OFFSET: u64 = 2_000_003;

/// Where an episode is, handed to the observer of [`episode_returns_with`]
/// after the reset (`t` = 0) and after every step.
pub struct Moment<'a> {
    /// 0-based episode index.
    pub episode: usize,
    /// Steps taken in this episode.
    pub t: usize,
    /// Return so far.
    pub total: f64,
    pub env: &'a dyn Env,
    /// The observation the policy sees now (a pixel env's frame stack).
    pub obs: &'a [f32],
    /// The episode ends here (terminated, truncated or `max_steps`).
    pub done: bool,
}

/// Returns of `episodes` episodes of `policy` on `env`, each ended by
/// termination, truncation or `max_steps`.
pub fn episode_returns(
    env: &mut dyn Env,
    policy: &dyn Fn(&[f32]) -> usize,
    episodes: usize,
    max_steps: usize,
) -> Result<Vec<f64>> {
    let mut ignore = |_: Moment| Ok(());
    episode_returns_with(env, policy, episodes, max_steps, &mut ignore)
}

/// The env a run's evaluations during training step: built once (for a
/// Gymnasium env, one child process), seeded `seed + EVAL_SEED_OFFSET`,
/// so each evaluation continues its stream of start states and no two
/// evaluations see the same ones (a best checkpoint is not picked on the
/// states it is scored on).
pub struct EvalEnv {
    env: Box<dyn Env>,
    max_steps: usize,
    /// Every reset and action it was given, kept for an exact resume
    /// (`save_replay`); `None` where it is not.
    history: Option<Vec<Event>>,
}

impl EvalEnv {
    /// The evaluation env of the run `cfg` describes, its resets seeded
    /// `seed + EVAL_SEED_OFFSET + from_step` (a resumed run's from its step).
    pub fn new(cfg: &crate::config::Config, from_step: u64) -> Result<Self> {
        let seed = cfg
            .common
            .seed
            .wrapping_add(EVAL_SEED_OFFSET)
            .wrapping_add(from_step);
        Ok(Self {
            env: crate::envs::make(cfg.common.env, seed, cfg.pixel_settings())?,
            max_steps: cfg.eval.eval_max_steps,
            history: cfg.resumes_exactly().then(Vec::new),
        })
    }

    /// The evaluation env as it was after `events` (what
    /// [`EvalEnv::history`] gave, from the same `from_step`): made again
    /// and given them again.
    pub fn replayed(cfg: &crate::config::Config, from_step: u64, events: &[Event]) -> Result<Self> {
        let mut eval = Self::new(cfg, from_step)?;
        history::replay(eval.env.as_mut(), events)?;
        if let Some(h) = &mut eval.history {
            h.extend_from_slice(events);
        }
        Ok(eval)
    }

    /// Every reset and action so far, when kept.
    pub fn history(&self) -> Option<&[Event]> {
        self.history.as_deref()
    }

    /// Forgets the events after the first `len` (an evaluation cut short,
    /// which a resumed run evaluates again from its start).
    pub fn truncate_history(&mut self, len: usize) {
        if let Some(h) = &mut self.history {
            h.truncate(len);
        }
    }

    /// The evaluation env kept in `slot`, built there at the first call
    /// (a run that never evaluates builds none).
    pub fn in_slot<'s>(
        slot: &'s mut Option<EvalEnv>,
        cfg: &crate::config::Config,
        from_step: u64,
    ) -> Result<&'s mut EvalEnv> {
        let env = match slot.take() {
            Some(env) => env,
            None => EvalEnv::new(cfg, from_step)?,
        };
        Ok(slot.insert(env))
    }

    /// Returns of `episodes` greedy episodes of `policy`, from the next
    /// start states of the stream; Ctrl-C ends it early.
    pub fn returns(&mut self, policy: &dyn Fn(&[f32]) -> usize, episodes: usize) -> Result<Vec<f64>> {
        self.returns_with(policy, episodes, &mut |_: Moment| Ok(()))
    }

    /// As [`EvalEnv::returns`], calling `observe` at every moment.
    pub fn returns_with(
        &mut self,
        policy: &dyn Fn(&[f32]) -> usize,
        episodes: usize,
        observe: &mut dyn FnMut(Moment) -> Result<()>,
    ) -> Result<Vec<f64>> {
        let Some(kept) = self.history.take() else {
            return episode_returns_with(self.env.as_mut(), policy, episodes, self.max_steps, observe);
        };
        // Each reset (the moment at t = 0) and each action, in the order the env gets them.
        let events = std::cell::RefCell::new(kept);
        let recorded = |obs: &[f32]| {
            let a = policy(obs);
            events.borrow_mut().push(history::action(a));
            a
        };
        let mut observed = |m: Moment| {
            if m.t == 0 {
                events.borrow_mut().push(history::RESET);
            }
            observe(m)
        };
        let returns = episode_returns_with(
            self.env.as_mut(),
            &recorded,
            episodes,
            self.max_steps,
            &mut observed,
        );
        self.history = Some(events.into_inner());
        returns
    }
}

/// Returns of `episodes` greedy episodes of `policy` on a fresh env of
/// `cfg` seeded `seed + seed_offset` (each evaluation's own start states:
/// the offsets above), ended by `eval_max_steps` at the latest; Ctrl-C
/// ends it early with the episodes finished so far.
pub fn returns_on_fresh_env(
    cfg: &crate::config::Config,
    policy: &dyn Fn(&[f32]) -> usize,
    seed_offset: u64,
    episodes: usize,
) -> Result<Vec<f64>> {
    let seed = cfg.common.seed.wrapping_add(seed_offset);
    let mut env = crate::envs::make(cfg.common.env, seed, cfg.pixel_settings())?;
    let mut ignore = |_: Moment| Ok(());
    episode_returns_with(
        env.as_mut(),
        policy,
        episodes,
        cfg.eval.eval_max_steps,
        &mut ignore,
    )
}

/// As [`episode_returns`], calling `observe` at every moment (to render it).
/// Ctrl-C (`interrupt::requested`) ends it early, with the returns of the
/// episodes finished so far.
pub fn episode_returns_with(
    env: &mut dyn Env,
    policy: &dyn Fn(&[f32]) -> usize,
    episodes: usize,
    max_steps: usize,
    observe: &mut dyn FnMut(Moment) -> Result<()>,
) -> Result<Vec<f64>> {
    let mut returns = Vec::with_capacity(episodes.min(10_000));
    for episode in 0..episodes {
        if interrupt::requested() {
            break;
        }
        let mut obs = env.reset()?;
        let mut total = 0.0;
        observe(Moment {
            episode,
            t: 0,
            total,
            env,
            obs: &obs,
            done: false,
        })?;
        for t in 1..=max_steps {
            let step = env.step(policy(&obs))?;
            total += step.reward;
            observe(Moment {
                episode,
                t,
                total,
                env,
                obs: &step.obs,
                done: step.done() || t == max_steps,
            })?;
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        returns.push(total);
    }
    Ok(returns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::CartPole;

    #[test]
    fn returns_are_capped_by_max_steps_and_seeded() {
        let push_right = |_: &[f32]| 1;
        let short = episode_returns(&mut CartPole::new(0), &push_right, 3, 5).expect("runs");
        assert_eq!(short, vec![5.0; 3]);
        let a = episode_returns(&mut CartPole::new(4), &push_right, 4, 500).expect("runs");
        assert_eq!(
            a,
            episode_returns(&mut CartPole::new(4), &push_right, 4, 500).expect("runs")
        );
        assert!(a.iter().all(|&r| (5.0..30.0).contains(&r)), "{a:?}");
    }

    /// The evaluations during training step one env, so each starts its
    /// episodes from states no earlier evaluation saw.
    #[test]
    fn each_evaluation_during_training_starts_from_new_states() {
        let cfg = crate::config::load(None, &[]).expect("the default config");
        let mut eval = EvalEnv::new(&cfg, 0).expect("builds");
        let starts_of = |eval: &mut EvalEnv| {
            let mut starts = Vec::new();
            let mut observe = |m: Moment| {
                if m.t == 0 {
                    starts.push(m.obs.to_vec());
                }
                Ok(())
            };
            eval.returns_with(&|_: &[f32]| 0, 10, &mut observe).expect("runs");
            starts
        };
        let (first, second) = (starts_of(&mut eval), starts_of(&mut eval));
        assert_eq!((first.len(), second.len()), (10, 10));
        assert!(
            first.iter().all(|s| !second.contains(s)),
            "no start state seen twice"
        );
        // A fresh evaluation env of the same run replays the first evaluation's.
        let mut again = EvalEnv::new(&cfg, 0).expect("builds");
        assert_eq!(starts_of(&mut again), first);
    }
}
