//! Saving and loading network weights and training state as safetensors,
//! written whole or not at all (`crate::files`), so a run killed mid-write
//! or a full disk never leaves a torn checkpoint. [`load_into`] is the one weight loader: every
//! reader (eval, resume, the best weights) checks names and shapes through it.
//! The training loop's counters are saved beside the weights ([`Counters`]).

use std::collections::HashMap;
use std::path::Path;

use tch::Tensor;
use tch::nn::VarStore;

use crate::config::Config;
use crate::envs;
use crate::error::{Error, Result};
use crate::files;
use crate::model::{InitRng, QNetwork};

/// Writes `vs` to `path` (a `.safetensors`) atomically.
pub fn save(vs: &VarStore, path: &Path) -> Result<()> {
    let named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    save_named(&named, path)
}

/// Writes named tensors to `path` (a `.safetensors`) atomically, on the CPU
/// whatever device trained them.
pub fn save_named(named: &[(String, Tensor)], path: &Path) -> Result<()> {
    files::write_whole(path, &safetensors_bytes(named)?)
}

/// The safetensors file for `named`, in memory: an 8-byte little-endian
/// header length, the JSON header (dtype, shape and byte range of each
/// tensor, by name), padded with spaces to 8 bytes, then the data. We
/// write it ourselves so that the file is written in one piece and a full
/// disk is a plain I/O error (tch's writer reports it in Debug text and
/// leaves the file cut).
fn safetensors_bytes(named: &[(String, Tensor)]) -> Result<Vec<u8>> {
    let mut sorted: Vec<&(String, Tensor)> = named.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    for (name, tensor) in sorted {
        let t = tensor.to_device(tch::Device::Cpu).contiguous();
        let (dtype, width) = match t.kind() {
            tch::Kind::Float => ("F32", 4),
            tch::Kind::Double => ("F64", 8),
            tch::Kind::Int64 => ("I64", 8),
            tch::Kind::Int16 => ("I16", 2),
            kind => {
                return Err(Error::Input(format!(
                    "cannot save '{name}': {kind:?} tensors are not saved"
                )));
            }
        };
        let numel = t.numel();
        let mut bytes = vec![0u8; numel * width];
        t.f_copy_data_u8(&mut bytes, numel)?;
        let begin = data.len();
        data.extend_from_slice(&bytes);
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": dtype, "shape": t.size(), "data_offsets": [begin, data.len()]}),
        );
    }
    let mut json = serde_json::to_vec(&header).map_err(|e| Error::Input(e.to_string()))?;
    json.resize(json.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + json.len() + data.len());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&data);
    Ok(out)
}

/// Reads every tensor of a `.safetensors` file, by name.
pub fn load_named(path: &Path) -> Result<HashMap<String, Tensor>> {
    if !path.is_file() {
        return Err(Error::Input(format!(
            "checkpoint {} does not exist",
            path.display()
        )));
    }
    // An I/O error in plain words first; what libtorch then refuses is the
    // file's contents (its messages name the path again, in Debug text).
    std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let named = Tensor::read_safetensors(path).map_err(|_| {
        Error::Input(format!(
            "checkpoint {} is not a safetensors file (or is truncated)",
            path.display()
        ))
    })?;
    Ok(named.into_iter().collect())
}

/// Copies the tensors named `prefix` + a variable's name from `named`
/// (read from `path`) into `vs`, checking that each is there with the
/// variable's shape. With an empty `prefix` the file must hold exactly
/// `vs`'s variables. `network` describes `vs` for the message
/// (`4 → [16, 64, 16] → 2`).
pub fn load_into(
    vs: &VarStore,
    named: &HashMap<String, Tensor>,
    prefix: &str,
    path: &Path,
    network: &str,
) -> Result<()> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    let bad = |m: String| Error::Input(format!("checkpoint {}: {m}", path.display()));
    for (name, mut var) in vars {
        let key = format!("{prefix}{name}");
        let Some(saved) = named.get(&key) else {
            return Err(bad(format!(
                "no tensor '{key}', which the config's network {network} needs; it was saved for another network"
            )));
        };
        if saved.kind() != var.kind() {
            return Err(bad(format!(
                "'{key}' holds {:?}, but the config's network {network} has {:?} weights",
                saved.kind(),
                var.kind()
            )));
        }
        if saved.size() != var.size() {
            return Err(bad(format!(
                "'{key}' has shape {:?}, but the config's network {network} needs {:?}",
                saved.size(),
                var.size()
            )));
        }
        tch::no_grad(|| var.f_copy_(saved)).map_err(|e| bad(format!("'{key}': {e}")))?;
    }
    if prefix.is_empty() && named.len() != vs.variables().len() {
        return Err(bad(format!(
            "holds {} tensors, the config's network {network} has {}",
            named.len(),
            vs.variables().len()
        )));
    }
    Ok(())
}

/// Loads weights saved by [`save`] into `vs` (see [`load_into`]).
pub fn load(vs: &VarStore, path: &Path, network: &str) -> Result<()> {
    load_into(vs, &load_named(path)?, "", path, network)
}

/// The training loop's counters, saved with the weights so that a resumed
/// run continues the same step and episode numbering.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub global_step: u64,
    pub episodes: u64,
    pub solved_at_episode: Option<u64>,
    pub best_score: Option<f64>,
    /// The step of the evaluation that scored `best_score`.
    pub best_step: Option<u64>,
    pub wall_seconds: f64,
}

impl Counters {
    pub fn to_named(&self) -> Vec<(String, Tensor)> {
        let ints = [
            self.global_step as i64,
            self.episodes as i64,
            self.solved_at_episode.map_or(-1, |e| e as i64),
            self.best_step.map_or(-1, |s| s as i64),
        ];
        let floats = [self.best_score.unwrap_or(f64::NAN), self.wall_seconds];
        vec![
            ("loop.counters".into(), Tensor::from_slice(&ints)),
            ("loop.floats".into(), Tensor::from_slice(&floats)),
        ]
    }

    /// Reads what [`Counters::to_named`] wrote; names the first missing or
    /// malformed entry. The error is that entry's message alone (`String`):
    /// the one caller knows the checkpoint file and names it.
    pub fn from_named(named: &HashMap<String, Tensor>) -> std::result::Result<Self, String> {
        let get = |k: &str, kind: tch::Kind| match named.get(k) {
            None => Err(format!("missing '{k}'")),
            Some(t) if t.kind() != kind || t.dim() != 1 => Err(format!(
                "'{k}' holds {:?} of shape {:?}, expected one row of {kind:?}",
                t.kind(),
                t.size()
            )),
            Some(t) => Ok(t),
        };
        let ints =
            Vec::<i64>::try_from(get("loop.counters", tch::Kind::Int64)?).map_err(|e| e.to_string())?;
        let floats =
            Vec::<f64>::try_from(get("loop.floats", tch::Kind::Double)?).map_err(|e| e.to_string())?;
        // A resume file from before the best evaluation's step was kept has 3 counters.
        if !(3..=4).contains(&ints.len()) || floats.len() != 2 || ints.iter().take(2).any(|&v| v < 0) {
            return Err("'loop.counters' or 'loop.floats' has the wrong length or a negative count".into());
        }
        // What a run can have done: at most one episode a step, a solved
        // episode among them, finite seconds, and fewer steps than 2^50
        // (a century at 300 000 steps a second).
        let (step, episodes, solved) = (ints[0], ints[1], ints[2]);
        if step > 1 << 50 || episodes > step || solved > episodes {
            return Err(format!(
                "'loop.counters' claims step {step}, {episodes} episodes, solved at episode {solved}: no run gets there (at most one episode a step, steps below 2^50)"
            ));
        }
        if !floats[1].is_finite() || floats[1] < 0.0 || floats[0].is_infinite() {
            return Err(format!(
                "'loop.floats' claims best score {} and {} wall seconds: a score is finite (or NaN for none), seconds finite and not negative",
                floats[0], floats[1]
            ));
        }
        Ok(Self {
            global_step: ints[0] as u64,
            episodes: ints[1] as u64,
            solved_at_episode: (ints[2] >= 0).then_some(ints[2] as u64),
            best_score: (!floats[0].is_nan()).then_some(floats[0]),
            best_step: ints
                .get(3)
                .and_then(|&s| (0..=step).contains(&s).then_some(s as u64)),
            wall_seconds: floats[1],
        })
    }
}

/// Loads a run's weights into a network shaped by its config.
pub fn load_network(cfg: &Config, path: &Path) -> Result<QNetwork> {
    let probe = envs::make(cfg.common.env, 0, cfg.pixel_settings())?;
    let (obs_dim, n_actions) = (probe.observation_dim(), probe.n_actions());
    // The weights are overwritten from the file; the draw only shapes them.
    let net = QNetwork::from_config(cfg, obs_dim, n_actions, tch::Device::Cpu, &mut InitRng::new(0))?;
    load(&net.vs, path, &crate::model::describe(cfg, obs_dim, n_actions))?;
    if !net.is_finite() {
        return Err(Error::Input(format!(
            "checkpoint {} holds NaN or infinite weights: there is no policy in it to evaluate or export (a run that diverged keeps its last finite checkpoint in latest.safetensors)",
            path.display()
        )));
    }
    Ok(net)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{InitRng, QNetwork};

    #[test]
    fn save_then_load_restores_the_weights_and_leaves_no_temp_file() {
        let dir = std::env::temp_dir().join(format!("trainer-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join("latest.safetensors");
        let a = QNetwork::mlp(4, &[8], 2, &mut InitRng::new(1)).expect("net");
        save(&a.vs, &path).expect("save");
        let b = QNetwork::mlp(4, &[8], 2, &mut InitRng::new(2)).expect("net");
        load(&b.vs, &path, "4 → [8] → 2").expect("load");
        let x = tch::Tensor::ones([1, 4], (tch::Kind::Float, tch::Device::Cpu));
        assert!(a.forward(&x).equal(&b.forward(&x)));
        let names: Vec<_> = std::fs::read_dir(&dir)
            .map(|d| d.filter_map(|e| e.ok()).map(|e| e.file_name()).collect())
            .unwrap_or_default();
        assert_eq!(names, vec![std::ffi::OsString::from("latest.safetensors")]);

        let wrong = QNetwork::mlp(4, &[9], 2, &mut InitRng::new(3)).expect("net");
        let err = load(&wrong.vs, &path, "4 → [9] → 2")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.starts_with("checkpoint ") && !err.contains('\n'), "{err}");
        assert!(err.contains("needs [9]"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn our_safetensors_read_back_with_every_dtype_we_write() {
        let dir = std::env::temp_dir().join(format!("trainer-ckpt-st-{}", std::process::id()));
        let path = dir.join("state.safetensors");
        let named = vec![
            (
                "b.f32".to_string(),
                Tensor::from_slice(&[1.5f32, -2.0, 3.25]).view([3, 1]),
            ),
            ("a.f64".to_string(), Tensor::from_slice(&[f64::MAX, 0.1])),
            ("c.i64".to_string(), Tensor::from_slice(&[i64::MIN, 7])),
            ("d.empty".to_string(), Tensor::from_slice::<f32>(&[])),
        ];
        save_named(&named, &path).expect("save");
        let back = load_named(&path).expect("load");
        assert_eq!(back.len(), named.len());
        for (name, t) in &named {
            let got = &back[name];
            assert_eq!((got.kind(), got.size()), (t.kind(), t.size()), "{name}");
            assert!(got.equal(t), "{name}");
        }
        let bytes = std::fs::read(&path).unwrap_or_default();
        let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap_or_default()) as usize;
        assert_eq!(header_len % 8, 0, "the header is padded to 8 bytes");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn counters_round_trip_through_named_tensors() {
        let c = Counters {
            global_step: 1234,
            episodes: 56,
            solved_at_episode: Some(40),
            best_score: Some(321.5),
            best_step: Some(900),
            wall_seconds: 9.25,
        };
        let named = c.to_named().into_iter().collect();
        assert_eq!(Counters::from_named(&named), Ok(c));
        let none = Counters::default();
        let named = none.to_named().into_iter().collect();
        assert_eq!(Counters::from_named(&named), Ok(none));
    }

    #[test]
    fn counters_no_run_can_reach_are_refused() {
        let claim = |step: u64, episodes: u64, wall: f64| {
            let c = Counters {
                global_step: step,
                episodes,
                solved_at_episode: None,
                best_score: None,
                best_step: None,
                wall_seconds: wall,
            };
            Counters::from_named(&c.to_named().into_iter().collect())
        };
        assert!(claim(1 << 62, 10, 1.0).is_err_and(|m| m.contains("claims step 4611686018427387904")));
        assert!(claim(100, 101, 1.0).is_err_and(|m| m.contains("at most one episode a step")));
        assert!(claim(100, 10, f64::NAN).is_err_and(|m| m.contains("NaN wall seconds")));
        assert!(claim(100, 10, -1.0).is_err());
        assert!(claim(100, 10, 1.0).is_ok());
    }
}
