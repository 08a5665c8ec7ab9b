//! `num_envs` copies of one Gymnasium env in one child process, as one
//! Gymnasium `SyncVectorEnv`: a vector step is one request (every copy's
//! action) and one reply (every copy's step), where N single envs would
//! cost N processes and N round trips. The child resets a copy in the step
//! its episode ends and sends both the final observation and the next
//! episode's first, so the caller stores the true final observation and
//! its copy goes on from the new one, as with our own envs. Seeds are
//! Gymnasium's: `reset(seed)` seeds copy i with seed + i, later episodes
//! reset unseeded, exactly as `num_envs` single `GymEnv`s seeded seed + i.

use super::bridge::Bridge;
use super::{BridgeError, GymSpec, STEP_HEAD, python, readable, spec, step_head, timeout};
use crate::env::{EnvError, Step};

/// The child running the copies, and the buffers its replies are read into.
pub struct GymVector {
    name: &'static str,
    spec: GymSpec,
    /// `None` once the child failed (the run stops with that error).
    bridge: Option<Bridge>,
    seed: u64,
    raw: Vec<u8>,
    rows: Vec<f32>,
}

impl GymVector {
    /// Starts the child with `n` copies of `name` (`gym:<id>`); copy i's
    /// first episode is seeded `seed + i`. Images are refused: the pixel
    /// pipeline wraps one env at a time.
    pub fn new(name: &'static str, seed: u64, n: usize) -> Result<Self, EnvError> {
        let failed = |cause| EnvError::Bridge {
            env: name.to_string(),
            cause,
        };
        let known = spec(name).map_err(failed)?;
        if known.is_image() {
            return Err(failed(BridgeError::Spaces(format!(
                "its observations are images, which go through the pixel pipeline one env at a time; num_envs = {n} steps vector observations only"
            ))));
        }
        let id = name.strip_prefix("gym:").unwrap_or(name);
        let bridge = timeout()
            .and_then(|t| Bridge::spawn(&python(), id, Some(n), t))
            .and_then(|bridge| {
                readable(&bridge.spec)?;
                if bridge.spec.num_envs != n {
                    return Err(BridgeError::Protocol(format!(
                        "started {} copies where {n} were asked for",
                        bridge.spec.num_envs
                    )));
                }
                Ok(bridge)
            })
            .map_err(failed)?;
        Ok(Self {
            name,
            spec: bridge.spec.clone(),
            bridge: Some(bridge),
            seed,
            raw: Vec::new(),
            rows: Vec::new(),
        })
    }

    /// How many copies the child steps.
    pub fn len(&self) -> usize {
        self.spec.num_envs
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn spec(&self) -> &GymSpec {
        &self.spec
    }

    /// Every copy's first observation (`reset(seed)`), one per copy.
    pub fn reset(&mut self) -> Result<Vec<Vec<f32>>, EnvError> {
        let seed = self.seed;
        let (n, dim) = (self.len(), self.spec.obs_len());
        let result = self
            .bridge
            .as_mut()
            .ok_or(BridgeError::Stopped)
            .and_then(|bridge| {
                bridge.request(b'R', seed)?;
                bridge.status()?;
                bridge.read_rows(n, &mut self.raw, &mut self.rows)
            });
        result.map_err(|cause| self.fail(cause))?;
        Ok(self.rows.chunks_exact(dim).map(<[f32]>::to_vec).collect())
    }

    /// One vector step: copy i takes `actions[i]`; its step goes into
    /// `steps` (cleared first) and, where its episode ended, the next
    /// episode's first observation into `resets[i]`.
    pub fn step(
        &mut self,
        actions: &[usize],
        steps: &mut Vec<Step>,
        resets: &mut [Option<Vec<f32>>],
    ) -> Result<(), EnvError> {
        let result = self.try_step(actions, steps, resets);
        result.map_err(|cause| self.fail(cause))
    }

    fn try_step(
        &mut self,
        actions: &[usize],
        steps: &mut Vec<Step>,
        resets: &mut [Option<Vec<f32>>],
    ) -> Result<(), BridgeError> {
        let (n, dim) = (self.len(), self.spec.obs_len());
        let bridge = self.bridge.as_mut().ok_or(BridgeError::Stopped)?;
        let body: Vec<u8> = actions.iter().flat_map(|&a| (a as u32).to_le_bytes()).collect();
        bridge.request_with(b'V', n as u64, &body)?;
        bridge.status()?;
        let mut heads = vec![0u8; n * STEP_HEAD];
        bridge.read_exact(&mut heads)?;
        let (rewards, flags) = heads.split_at(n * 8);
        let (terminated, truncated) = flags.split_at(n);
        let flags = (0..n)
            .map(|i| {
                let mut head = [0u8; STEP_HEAD];
                head[..8].copy_from_slice(&rewards[i * 8..i * 8 + 8]);
                (head[8], head[9]) = (terminated[i], truncated[i]);
                step_head(&head)
            })
            .collect::<Result<Vec<_>, _>>()?;
        bridge.read_rows(n, &mut self.raw, &mut self.rows)?;
        steps.clear();
        for ((reward, terminated, truncated), obs) in flags.iter().copied().zip(self.rows.chunks_exact(dim)) {
            steps.push(Step {
                obs: obs.to_vec(),
                reward,
                terminated,
                truncated,
            });
        }
        let ended = steps.iter().filter(|s| s.done()).count();
        bridge.read_rows(ended, &mut self.raw, &mut self.rows)?;
        let mut firsts = self.rows.chunks_exact(dim);
        for (step, reset) in steps.iter().zip(resets.iter_mut()) {
            *reset = step.done().then(|| firsts.next().map(<[f32]>::to_vec)).flatten();
        }
        Ok(())
    }

    fn fail(&mut self, cause: BridgeError) -> EnvError {
        self.bridge = None;
        EnvError::Bridge {
            env: self.name.to_string(),
            cause,
        }
    }
}
