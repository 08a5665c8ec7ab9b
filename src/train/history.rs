//! What an exact resume (`save_replay = true`) keeps beyond the weights,
//! the optimiser and the counters, so that a run stopped by Ctrl-C or
//! SIGTERM and resumed continues bit for bit as if it had never stopped.
//!
//! No observation is stored. Our envs (and Gymnasium's, seeded) are
//! deterministic from their seeds, so the actions each was given are
//! enough: a resumed run makes its envs again from the same seeds and
//! replays those actions through the code that first took them
//! (`DqnRun::replay`), which stores the same transitions in the same
//! replay slots, leaves every env in the same episode at the same step and
//! the evaluation env at the same point of its stream of start states.
//! Then what the replay cannot redo is set back: the generators' positions,
//! the replay's priorities (learnt, not stepped), the step of the next
//! loss point. Two bytes a step, where the buffer itself would be a state
//! of f32s (or a frame of bytes) a slot; resuming costs the env steps again,
//! not the network's. Each env's observation at the stop is saved too and
//! checked after the replay: an env that is not deterministic from its seed
//! is refused in one line, never continued on another trajectory.

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha12Rng;
use tch::Tensor;

use crate::env::history::Event;

/// A saved entry that cannot be read back: the entry and what is wrong
/// with it. The caller names the checkpoint file.
#[derive(Debug, Clone, PartialEq)]
pub struct BadState(pub String);

impl std::fmt::Display for BadState {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// What reading a saved entry gives.
pub type Read<T> = std::result::Result<T, BadState>;

/// The generator exploration and replay sampling draw from, seeded as
/// rand's `StdRng::seed_from_u64` is (the same ChaCha12 stream).
pub fn generator(seed: u64) -> ChaCha12Rng {
    ChaCha12Rng::seed_from_u64(seed)
}

/// A generator's whole state: its key, stream and position in it.
pub fn generator_state(rng: &ChaCha12Rng) -> Tensor {
    let seed = rng.get_seed();
    let mut words: Vec<i64> = seed
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect();
    let pos = rng.get_word_pos();
    words.push(rng.get_stream() as i64);
    words.push(pos as u64 as i64);
    words.push((pos >> 64) as u64 as i64);
    Tensor::from_slice(&words)
}

/// The generator [`generator_state`] saved.
pub fn generator_from(state: &Tensor) -> Read<ChaCha12Rng> {
    let words = Vec::<i64>::try_from(state).map_err(|e| BadState(e.to_string()))?;
    if words.len() != 7 {
        return Err(BadState(format!(
            "a generator state has 7 words, this one {}",
            words.len()
        )));
    }
    let mut seed = [0u8; 32];
    for (chunk, word) in seed.chunks_exact_mut(8).zip(&words) {
        chunk.copy_from_slice(&word.to_le_bytes());
    }
    let mut rng = ChaCha12Rng::from_seed(seed);
    rng.set_stream(words[4] as u64);
    rng.set_word_pos(u128::from(words[5] as u64) | (u128::from(words[6] as u64) << 64));
    Ok(rng)
}

/// The named tensors of a resume state, read with the messages a bad one gets.
pub struct Saved<'a> {
    pub named: &'a HashMap<String, Tensor>,
}

impl Saved<'_> {
    /// Whether the state was written for an exact resume.
    pub fn is_exact(&self) -> bool {
        self.named.contains_key("exact.actions")
    }

    pub fn tensor(&self, name: &str) -> Read<&Tensor> {
        self.named
            .get(name)
            .ok_or_else(|| BadState(format!("missing '{name}' (written by save_replay = true)")))
    }

    pub fn int(&self, name: &str) -> Read<i64> {
        let t = self.tensor(name)?;
        match Vec::<i64>::try_from(t) {
            Ok(v) if v.len() == 1 => Ok(v[0]),
            _ => Err(BadState(format!("'{name}' is not one integer"))),
        }
    }

    pub fn events(&self, name: &str) -> Read<Vec<Event>> {
        let t = self.tensor(name)?;
        if t.kind() != tch::Kind::Int16 || t.dim() != 1 {
            return Err(BadState(format!("'{name}' is not a row of i16 actions")));
        }
        Vec::<i16>::try_from(t).map_err(|e| BadState(e.to_string()))
    }

    pub fn floats(&self, name: &str) -> Read<Vec<f64>> {
        let t = self.tensor(name)?;
        Vec::<f64>::try_from(&t.to_kind(tch::Kind::Double).view(-1)).map_err(|e| BadState(e.to_string()))
    }
}

/// One integer as a tensor of its own.
pub fn int(value: u64) -> Tensor {
    Tensor::from_slice(&[value as i64])
}

/// A history as a tensor.
pub fn events(events: &[Event]) -> Tensor {
    Tensor::from_slice(events)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, rngs::StdRng};

    #[test]
    fn the_generator_is_std_rngs_stream_and_its_saved_state_continues_it() {
        let (mut ours, mut std) = (generator(7), StdRng::seed_from_u64(7));
        for _ in 0..1000 {
            assert_eq!(ours.random::<u64>(), std.random::<u64>());
        }
        let _: f64 = ours.random(); // mid-block
        let mut back = generator_from(&generator_state(&ours)).expect("state");
        for _ in 0..100 {
            assert_eq!(back.random::<f64>(), ours.random::<f64>());
        }
    }

    #[test]
    fn a_resume_state_without_exact_keys_is_not_exact_and_says_what_is_missing() {
        let named = HashMap::new();
        let saved = Saved { named: &named };
        assert!(!saved.is_exact());
        assert!(
            saved
                .int("exact.env_step")
                .unwrap_err()
                .0
                .contains("exact.env_step")
        );
    }
}
