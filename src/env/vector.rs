//! N copies of an env stepped in lockstep, as Gymnasium's `SyncVectorEnv`
//! steps them and `RecordEpisodeStatistics` counts their episodes: each
//! copy keeps its own observation, episode return and length. Like every
//! env here it never resets behind the caller's back: [`VectorEnv::step`]
//! hands back the true next observation (the final one at an episode's
//! end), and [`VectorEnv::advance`] then moves the copy on, resetting it
//! where its episode ended, so the learner stores the final observation
//! and the copy starts its next episode in the same vector step.

use super::{Env, EnvError, Step};

/// An episode that ended: its return (the env's rewards, unshaped) and length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub episode_return: f64,
    pub length: u64,
}

/// One copy, the observation its next action is taken on, and its episode so far.
struct Copy {
    env: Box<dyn Env>,
    obs: Vec<f32>,
    episode_return: f64,
    length: u64,
}

/// The copies, each reset once when the vector is made.
pub struct VectorEnv {
    copies: Vec<Copy>,
}

impl VectorEnv {
    /// The copies `envs`, in the order their actions come (each reset now).
    pub fn new(envs: Vec<Box<dyn Env>>) -> Result<Self, EnvError> {
        let copies = envs
            .into_iter()
            .map(|mut env| {
                let obs = env.reset()?;
                Ok(Copy {
                    env,
                    obs,
                    episode_return: 0.0,
                    length: 0,
                })
            })
            .collect::<Result<_, EnvError>>()?;
        Ok(Self { copies })
    }

    /// How many copies step together.
    pub fn len(&self) -> usize {
        self.copies.len()
    }

    pub fn is_empty(&self) -> bool {
        self.copies.is_empty()
    }

    /// The first copy (every copy is the same env).
    pub fn first(&self) -> &dyn Env {
        self.copies[0].env.as_ref()
    }

    /// Copy `i`'s observation, on which its next action is taken.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.copies[i].obs
    }

    /// Every copy's observation, one row a copy, into `rows` (cleared first).
    pub fn observations_into(&self, rows: &mut Vec<f32>) {
        rows.clear();
        for copy in &self.copies {
            rows.extend_from_slice(&copy.obs);
        }
    }

    /// Copy `i`'s internal state (reward shaping reads it).
    pub fn state(&self, i: usize) -> Vec<f64> {
        self.copies[i].env.state()
    }

    /// Steps copy `i` with `action`; the step's reward joins its episode's return.
    pub fn step(&mut self, i: usize, action: usize) -> Result<Step, EnvError> {
        let copy = &mut self.copies[i];
        let step = copy.env.step(action)?;
        copy.episode_return += step.reward;
        copy.length += 1;
        Ok(step)
    }

    /// After copy `i`'s `step` was stored: its observation becomes the
    /// copy's, or at the episode's end the copy is reset and the episode
    /// that ended comes back.
    pub fn advance(&mut self, i: usize, step: Step) -> Result<Option<Episode>, EnvError> {
        let copy = &mut self.copies[i];
        if !step.done() {
            copy.obs = step.obs;
            return Ok(None);
        }
        let ended = Episode {
            episode_return: copy.episode_return,
            length: copy.length,
        };
        (copy.episode_return, copy.length) = (0.0, 0);
        copy.obs = copy.env.reset()?;
        Ok(Some(ended))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::{self, EnvId};
    use crate::pixels::PixelSettings;

    fn cartpole(seed: u64) -> Box<dyn Env> {
        envs::make(EnvId::CartPole, seed, PixelSettings::default()).expect("cartpole")
    }

    /// A vector step is N single steps of envs seeded alike: the same
    /// observations, rewards, flags and episode ends, copy by copy.
    #[test]
    fn a_vector_step_is_one_step_of_each_copy() {
        let seeds = [7u64, 8, 9];
        let mut vector = VectorEnv::new(seeds.iter().map(|&s| cartpole(s)).collect()).expect("vector");
        let mut alone: Vec<Box<dyn Env>> = seeds.iter().map(|&s| cartpole(s)).collect();
        let mut obs: Vec<Vec<f32>> = alone.iter_mut().map(|e| e.reset().expect("reset")).collect();
        let mut returns = vec![0.0; seeds.len()];
        let mut ended = 0;
        for t in 0..600 {
            for i in 0..seeds.len() {
                assert_eq!(vector.observation(i), &obs[i][..], "copy {i} at step {t}");
                let action = (t * 7 + i * 3) % 5 % 2;
                let step = vector.step(i, action).expect("step");
                let single = alone[i].step(action).expect("step");
                assert_eq!(step, single, "copy {i} at step {t}");
                returns[i] += single.reward;
                let episode = vector.advance(i, step).expect("advance");
                if single.done() {
                    assert_eq!(episode.map(|e| e.episode_return), Some(returns[i]));
                    returns[i] = 0.0;
                    obs[i] = alone[i].reset().expect("reset");
                    ended += 1;
                } else {
                    assert_eq!(episode, None);
                    obs[i] = single.obs;
                }
            }
        }
        assert!(ended > 10, "episodes ended and restarted ({ended})");
        let mut rows = Vec::new();
        vector.observations_into(&mut rows);
        assert_eq!(rows, obs.concat());
    }
}
