//! N copies of an env stepped in lockstep, as Gymnasium's `SyncVectorEnv`
//! steps them and `RecordEpisodeStatistics` counts their episodes: each
//! copy keeps its own observation, episode return and length. Like every
//! env here it never resets behind the caller's back: [`VectorEnv::step`]
//! hands back every copy's true next observation (the final one at an
//! episode's end), and [`VectorEnv::advance`] then moves a copy on, to its
//! next episode where one ended, so the learner stores the final
//! observation and the copy starts its next episode in the same vector
//! step. The copies are our envs, one `Env` each, or a Gymnasium env's
//! copies in one child process ([`GymVector`]: one request a vector step),
//! which has already reset a copy when its step comes back.

use super::gym::GymVector;
use super::{Env, EnvError, Step};

/// An episode that ended: its return (the env's rewards, unshaped) and length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Episode {
    pub episode_return: f64,
    pub length: u64,
}

/// Where the copies run.
enum Copies {
    /// One `Env` a copy, in this process.
    Own(Vec<Box<dyn Env>>),
    /// One Gymnasium child stepping them all; `resets[i]` holds copy i's
    /// next first observation from the vector step in which its episode ended.
    Gym {
        child: Box<GymVector>,
        resets: Vec<Option<Vec<f32>>>,
    },
}

/// A copy's observation, on which its next action is taken, and its episode so far.
struct Copy {
    obs: Vec<f32>,
    episode_return: f64,
    length: u64,
}

impl Copy {
    fn new(obs: Vec<f32>) -> Self {
        Self {
            obs,
            episode_return: 0.0,
            length: 0,
        }
    }
}

/// The copies, each reset once when the vector is made.
pub struct VectorEnv {
    envs: Copies,
    copies: Vec<Copy>,
    observation_dim: usize,
    n_actions: usize,
}

impl VectorEnv {
    /// The copies `envs`, in the order their actions come (each reset now).
    pub fn new(mut envs: Vec<Box<dyn Env>>) -> Result<Self, EnvError> {
        let copies = envs
            .iter_mut()
            .map(|env| env.reset().map(Copy::new))
            .collect::<Result<_, EnvError>>()?;
        let (observation_dim, n_actions) = envs
            .first()
            .map_or((0, 0), |env| (env.observation_dim(), env.n_actions()));
        Ok(Self {
            envs: Copies::Own(envs),
            copies,
            observation_dim,
            n_actions,
        })
    }

    /// The copies of a Gymnasium env that `child` steps (reset now).
    pub fn gym(mut child: GymVector) -> Result<Self, EnvError> {
        let copies: Vec<Copy> = child.reset()?.into_iter().map(Copy::new).collect();
        let (observation_dim, n_actions) = (child.spec().obs_len(), child.spec().n_actions);
        Ok(Self {
            envs: Copies::Gym {
                resets: vec![None; copies.len()],
                child: Box::new(child),
            },
            copies,
            observation_dim,
            n_actions,
        })
    }

    /// How many copies step together.
    pub fn len(&self) -> usize {
        self.copies.len()
    }

    pub fn is_empty(&self) -> bool {
        self.copies.is_empty()
    }

    /// Length of one copy's observation.
    pub fn observation_dim(&self) -> usize {
        self.observation_dim
    }

    /// Actions each copy takes, `0..n_actions()`.
    pub fn n_actions(&self) -> usize {
        self.n_actions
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

    /// Copy `i`'s internal state (reward shaping reads it; the shaping
    /// potentials are our envs', so a Gymnasium copy has none).
    pub fn state(&self, i: usize) -> Vec<f64> {
        match &self.envs {
            Copies::Own(envs) => envs[i].state(),
            Copies::Gym { .. } => Vec::new(),
        }
    }

    /// Steps copy i with `actions[i]`, every copy, into `steps` (cleared
    /// first); each step's reward joins its copy's episode return.
    pub fn step(&mut self, actions: &[usize], steps: &mut Vec<Step>) -> Result<(), EnvError> {
        match &mut self.envs {
            Copies::Own(envs) => {
                steps.clear();
                for (env, &action) in envs.iter_mut().zip(actions) {
                    steps.push(env.step(action)?);
                }
            }
            Copies::Gym { child, resets } => child.step(actions, steps, resets)?,
        }
        for (copy, step) in self.copies.iter_mut().zip(steps.iter()) {
            copy.episode_return += step.reward;
            copy.length += 1;
        }
        Ok(())
    }

    /// After copy `i`'s `step` was stored: its observation becomes the
    /// copy's, or at the episode's end the copy starts its next episode
    /// and the episode that ended comes back.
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
        copy.obs = match &mut self.envs {
            Copies::Own(envs) => envs[i].reset()?,
            Copies::Gym { resets, .. } => resets[i].take().ok_or_else(|| EnvError::Failed {
                env: format!("copy {i} of the Gymnasium vector env"),
                why: "its episode ended without a next first observation".into(),
            })?,
        };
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
        let mut steps = Vec::new();
        for t in 0..600 {
            for (i, o) in obs.iter().enumerate() {
                assert_eq!(vector.observation(i), &o[..], "copy {i} at step {t}");
            }
            let actions: Vec<usize> = (0..seeds.len()).map(|i| (t * 7 + i * 3) % 5 % 2).collect();
            vector.step(&actions, &mut steps).expect("step");
            for (i, step) in steps.drain(..).enumerate() {
                let action = actions[i];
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
