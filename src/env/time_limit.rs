//! Gymnasium's `TimeLimit` wrapper: sets `truncated` once an episode has
//! taken `max_episode_steps` steps. The envs themselves know nothing of
//! time limits, as in Gymnasium, where the limit is registered with the id.
//! Truncation never touches `terminated`: both can be set on one step.

use super::{Env, EnvError, Step};

/// An env with a step limit per episode.
pub struct TimeLimit {
    inner: Box<dyn Env>,
    max_episode_steps: usize,
    elapsed: usize,
}

impl TimeLimit {
    pub fn new(inner: Box<dyn Env>, max_episode_steps: usize) -> Self {
        Self {
            inner,
            max_episode_steps,
            elapsed: 0,
        }
    }
}

impl Env for TimeLimit {
    fn name(&self) -> &'static str {
        self.inner.name()
    }
    fn observation_dim(&self) -> usize {
        self.inner.observation_dim()
    }
    fn n_actions(&self) -> usize {
        self.inner.n_actions()
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.max_episode_steps)
    }
    fn reward_threshold(&self) -> f64 {
        self.inner.reward_threshold()
    }
    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        self.inner.observation_bounds()
    }
    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        self.elapsed = 0;
        self.inner.reset()
    }
    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let mut step = self.inner.step(action)?;
        self.elapsed += 1;
        step.truncated |= self.elapsed >= self.max_episode_steps;
        Ok(step)
    }
    fn state(&self) -> Vec<f64> {
        self.inner.state()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        let obs = self.inner.set_state(state)?;
        self.elapsed = 0;
        Ok(obs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::CartPole;

    #[test]
    fn truncates_at_the_limit_without_terminating_and_restarts_the_count() {
        let mut env = TimeLimit::new(Box::new(CartPole::new(0)), 3);
        env.set_state(&[0.0; 4]).ok();
        let flags: Vec<_> = (0..3)
            .map(|i| env.step(i % 2).expect("step"))
            .map(|s| (s.terminated, s.truncated))
            .collect();
        assert_eq!(flags, vec![(false, false), (false, false), (false, true)]);
        env.reset().expect("reset");
        assert!(
            !env.step(0).expect("step").truncated,
            "a reset starts the count again"
        );
    }
}
