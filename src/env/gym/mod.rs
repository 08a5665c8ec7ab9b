//! Any Gymnasium env, stepped in a Python child process: `--env gym:LunarLander-v3`.
//!
//! The child (`gym_bridge.py`, run with `python -c`) makes the env once and
//! then answers fixed-size binary requests over its stdin and stdout: a step
//! is 9 bytes out and 11 bytes plus the raw observation back, so the bridge
//! adds a pipe round trip per step and no parsing. Its one JSON message is
//! the header at start-up that describes the spaces.
//!
//! Which Python: `TRAINER_PYTHON`, else the project's venv
//! (`TRAINER_VENV`, default `~/.cache/trainer/torch-2.13.0`, where
//! `scripts/python-extras` installs Gymnasium and the envs' extras), else
//! `python3` on the `PATH`. Seeds pass through as Gymnasium intends: the
//! first reset is `reset(seed=seed)`, later ones `reset()`.
//!
//! The child can fail as nothing in this process can: it may exit, hang or
//! send what is not a reply. Each read waits at most `TRAINER_GYM_TIMEOUT`
//! seconds (default 60); a failure is the error `reset` or `step` returns,
//! naming the env and what happened (with the child's last line on stderr),
//! the child is stopped, and the training loop stops there with its
//! checkpoints. The wire protocol is `bridge.rs`.

mod bridge;
mod vector;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use serde::Deserialize;

use self::bridge::Bridge;
pub use self::bridge::BridgeError;
pub use self::vector::GymVector;
use super::{Env, EnvError, Step};
/// How long a reply may take by default, in seconds.
const DEFAULT_TIMEOUT_S: f64 = 60.0;

/// What the child says about its env at start-up.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct GymSpec {
    /// Gymnasium's id (`LunarLander-v3`).
    pub id: String,
    pub n_actions: usize,
    /// The first action's number in Gymnasium's `Discrete(n, start)`; ours start at 0.
    pub action_start: i64,
    pub obs_shape: Vec<usize>,
    /// `f32` (a vector), `u8` (an image, `[height, width]` or `[height, width, channels]`)
    /// or `bool` (planes, `[channels, height, width]` after the child moves the channels first).
    pub obs_dtype: String,
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    pub reward_threshold: Option<f64>,
    pub max_episode_steps: Option<usize>,
    /// Copies the child steps as one vector env (1: a single env).
    #[serde(default = "one")]
    pub num_envs: usize,
}

fn one() -> usize {
    1
}

impl GymSpec {
    /// The observation is an image (it goes through the pixel pipeline).
    pub fn is_image(&self) -> bool {
        self.obs_dtype == "u8"
    }

    /// The observation is boolean planes (MinAtar's), sent channel-major as 0/1 bytes.
    pub fn is_planes(&self) -> bool {
        self.obs_dtype == "bool"
    }

    /// Planes' channels, rows and columns.
    pub fn planes(&self) -> Option<(usize, usize, usize)> {
        match (self.is_planes(), self.obs_shape.as_slice()) {
            (true, [c, h, w]) => Some((*c, *h, *w)),
            _ => None,
        }
    }

    /// Numbers in one observation.
    pub fn obs_len(&self) -> usize {
        self.obs_shape.iter().product()
    }

    /// Bytes of one observation on the pipe.
    fn obs_bytes(&self) -> usize {
        self.obs_len() * if self.is_image() || self.is_planes() { 1 } else { 4 }
    }

    /// An image's height, width and channels.
    pub fn image_dims(&self) -> Option<(usize, usize, usize)> {
        match (self.is_image(), self.obs_shape.as_slice()) {
            (true, [h, w]) => Some((*h, *w, 1)),
            (true, [h, w, c]) => Some((*h, *w, *c)),
            _ => None,
        }
    }
}

/// The name trainer uses for Gymnasium's `id`: `gym:<id>`.
pub fn name_of(id: &str) -> String {
    format!("gym:{id}")
}

/// What this process knows of one Gymnasium env: its spec, read once, and
/// a child that has started but not been reset, kept for the next env
/// built of that name (so learning an env's spaces costs no extra process).
struct Known {
    /// The spec, or the first failure's message (`String`: a `BridgeError`
    /// holds an `io::Error`, which cannot be cloned to be said again).
    spec: Result<&'static GymSpec, String>,
    idle: Option<Bridge>,
}

fn registry() -> &'static Mutex<HashMap<&'static str, Known>> {
    static KNOWN: OnceLock<Mutex<HashMap<&'static str, Known>>> = OnceLock::new();
    KNOWN.get_or_init(Default::default)
}

/// The spaces of `name` (`gym:<id>`). The first call starts the env's
/// child to read them; the child is kept for the first env built of that
/// name. A name that cannot run says why, each time (one try a process).
pub fn spec(name: &'static str) -> Result<&'static GymSpec, BridgeError> {
    let mut known = registry().lock().map_err(|_| BridgeError::Poisoned)?;
    if let Some(k) = known.get(name) {
        return k.spec.clone().map_err(BridgeError::Refused);
    }
    let id = name.strip_prefix("gym:").unwrap_or(name);
    let started = timeout()
        .and_then(|t| Bridge::spawn(&python(), id, None, t))
        .and_then(|bridge| {
            readable(&bridge.spec)?;
            Ok(bridge)
        });
    let (spec, idle) = match started {
        Ok(bridge) => {
            let spec: &'static GymSpec = Box::leak(Box::new(bridge.spec.clone()));
            (Ok(spec), Some(bridge))
        }
        Err(e) => (Err(e.to_string()), None),
    };
    known.insert(
        name,
        Known {
            spec: spec.clone(),
            idle,
        },
    );
    spec.map_err(BridgeError::Refused)
}

/// Refuses spaces trainer cannot learn on.
fn readable(spec: &GymSpec) -> Result<(), BridgeError> {
    if spec.n_actions == 0 {
        return Err(BridgeError::Spaces("its action space has no actions".into()));
    }
    let bytes = spec.is_image() || spec.is_planes();
    if !bytes && (spec.low.len() != spec.obs_len() || spec.high.len() != spec.obs_len()) {
        return Err(BridgeError::Spaces(
            "its header's bounds do not match its observation shape".into(),
        ));
    }
    if spec.is_image() && spec.image_dims().is_none_or(|(_, _, c)| c != 1 && c != 3) {
        return Err(BridgeError::Spaces(format!(
            "its image observations have shape {:?}; trainer reads [height, width] or [height, width, 1 or 3]",
            spec.obs_shape
        )));
    }
    Ok(())
}

/// The child `spec` kept for `name`, if it has not been taken.
fn take_idle(name: &str) -> Option<Bridge> {
    registry().lock().ok()?.get_mut(name)?.idle.take()
}

/// The interpreter the child runs on.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("TRAINER_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = std::env::var_os("TRAINER_VENV").map(PathBuf::from).or_else(|| {
        let cache = std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
        Some(cache.join("trainer").join("torch-2.13.0"))
    });
    match venv.map(|v| v.join("bin").join("python")) {
        Some(p) if p.is_file() => p,
        _ => PathBuf::from("python3"),
    }
}

/// `TRAINER_GYM_TIMEOUT` (seconds, 0.001 to 1 000 000), 60 s where unset
/// or empty; anything else set there is an error naming it and what is allowed.
fn timeout() -> Result<Duration, BridgeError> {
    match std::env::var_os("TRAINER_GYM_TIMEOUT") {
        Some(raw) if !raw.to_string_lossy().trim().is_empty() => parse_timeout(&raw.to_string_lossy()),
        _ => Ok(Duration::from_secs_f64(DEFAULT_TIMEOUT_S)),
    }
}

/// A `TRAINER_GYM_TIMEOUT` value in seconds.
fn parse_timeout(raw: &str) -> Result<Duration, BridgeError> {
    match raw.trim().parse::<f64>() {
        Ok(secs) if (0.001..=1e6).contains(&secs) => Ok(Duration::from_secs_f64(secs)),
        _ => Err(BridgeError::TimeoutSetting(raw.to_string())),
    }
}

/// A Gymnasium env behind the bridge.
pub struct GymEnv {
    name: &'static str,
    spec: GymSpec,
    bridge: Option<Bridge>,
    seed: u64,
    /// The first reset passes the seed, later ones do not.
    seeded: bool,
    raw: Vec<u8>,
    obs: Vec<f32>,
}

impl GymEnv {
    /// The env `name` (`gym:<id>`), its first reset seeded with `seed`: the
    /// child [`spec`] started if it is still idle, else a new one.
    pub fn new(name: &'static str, seed: u64) -> Result<Self, EnvError> {
        let failed = |cause| EnvError::Bridge {
            env: name.to_string(),
            cause,
        };
        spec(name).map_err(failed)?;
        let bridge = match take_idle(name) {
            Some(bridge) => bridge,
            None => {
                let id = name.strip_prefix("gym:").unwrap_or(name);
                Bridge::spawn(&python(), id, None, timeout().map_err(failed)?).map_err(failed)?
            }
        };
        Ok(Self::with_bridge(name, bridge, seed))
    }

    /// What the child said about its env.
    pub fn spec(&self) -> &GymSpec {
        &self.spec
    }

    fn with_bridge(name: &'static str, bridge: Bridge, seed: u64) -> Self {
        Self {
            name,
            spec: bridge.spec.clone(),
            bridge: Some(bridge),
            seed,
            seeded: false,
            raw: Vec::new(),
            obs: vec![0.0; 0],
        }
    }

    /// The unwrapped Gymnasium env's `state` attribute, in f64 (classic
    /// control keeps its dynamics' state there); empty when it has none.
    /// [`Env::state`] cannot ask the child (it takes `&self`), so this is apart.
    pub fn internal_state(&mut self) -> Result<Vec<f64>, EnvError> {
        let read = |bridge: &mut Bridge| -> Result<Vec<f64>, BridgeError> {
            bridge.request(b'G', 0)?;
            bridge.status()?;
            let mut len = [0u8; 4];
            bridge.read_exact(&mut len)?;
            let len = u32::from_le_bytes(len) as usize;
            if len > 1 << 20 {
                return Err(BridgeError::Protocol(format!("sent a state of {len} values")));
            }
            let mut raw = vec![0u8; len * 8];
            bridge.read_exact(&mut raw)?;
            Ok(raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect())
        };
        let result = self.bridge.as_mut().ok_or(BridgeError::Stopped).and_then(read);
        result.map_err(|cause| self.fail(cause))
    }

    /// Stops the child after a failure (later calls say it was stopped)
    /// and names the env around the cause.
    fn fail(&mut self, cause: BridgeError) -> EnvError {
        self.bridge = None;
        EnvError::Bridge {
            env: self.name.to_string(),
            cause,
        }
    }

    fn try_reset(&mut self) -> Result<(), BridgeError> {
        let bridge = self.bridge.as_mut().ok_or(BridgeError::Stopped)?;
        if self.seeded {
            bridge.request(b'r', 0)?;
        } else {
            bridge.request(b'R', self.seed)?;
            self.seeded = true;
        }
        bridge.status()?;
        bridge.read_obs(&mut self.raw, &mut self.obs)
    }

    fn try_step(&mut self, action: usize) -> Result<(f64, bool, bool), BridgeError> {
        let bridge = self.bridge.as_mut().ok_or(BridgeError::Stopped)?;
        bridge.request(b'S', action as u64)?;
        bridge.status()?;
        let mut head = [0u8; STEP_HEAD];
        bridge.read_exact(&mut head)?;
        let step = step_head(&head)?;
        bridge.read_obs(&mut self.raw, &mut self.obs)?;
        Ok(step)
    }
}

/// Bytes of a step's reward and flags on the pipe (f64, u8, u8).
const STEP_HEAD: usize = 10;

/// A step's reward and its terminated and truncated flags, from their
/// `STEP_HEAD` bytes; a flag other than 0 or 1, or a reward that is not
/// finite, is refused.
fn step_head(head: &[u8]) -> Result<(f64, bool, bool), BridgeError> {
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&head[..8]);
    let reward = f64::from_le_bytes(bytes);
    let flag = |b: u8| match b {
        0 => Ok(false),
        1 => Ok(true),
        other => Err(BridgeError::Protocol(format!(
            "sent flag byte {other} (0 or 1 expected)"
        ))),
    };
    let (terminated, truncated) = (flag(head[8])?, flag(head[9])?);
    if !reward.is_finite() {
        return Err(BridgeError::Refused(format!(
            "returned reward {reward}; trainer learns from finite rewards"
        )));
    }
    Ok((reward, terminated, truncated))
}

/// A child that was never reset goes back to the registry for the next env
/// of its name (an env built only to read its facts costs no process).
impl Drop for GymEnv {
    fn drop(&mut self) {
        if self.seeded {
            return;
        }
        if let (Some(bridge), Ok(mut known)) = (self.bridge.take(), registry().lock())
            && let Some(k) = known.get_mut(self.name)
        {
            k.idle.get_or_insert(bridge);
        }
    }
}

impl Env for GymEnv {
    fn name(&self) -> &'static str {
        self.name
    }

    fn observation_dim(&self) -> usize {
        self.spec.obs_len()
    }

    fn n_actions(&self) -> usize {
        self.spec.n_actions
    }

    fn max_episode_steps(&self) -> Option<usize> {
        self.spec.max_episode_steps
    }

    /// Gymnasium's `reward_threshold`; an env registered without one never counts as solved.
    fn reward_threshold(&self) -> f64 {
        self.spec.reward_threshold.unwrap_or(f64::INFINITY)
    }

    fn observation_bounds(&self) -> Vec<[f64; 2]> {
        if self.spec.is_image() {
            return vec![[0.0, 255.0]; self.spec.obs_len()];
        }
        if self.spec.is_planes() {
            return vec![[0.0, 1.0]; self.spec.obs_len()];
        }
        self.spec
            .low
            .iter()
            .zip(&self.spec.high)
            .map(|(&lo, &hi)| [lo.max(-1e9), hi.min(1e9)])
            .collect()
    }

    fn reset(&mut self) -> Result<Vec<f32>, EnvError> {
        match self.try_reset() {
            Ok(()) => Ok(self.obs.clone()),
            Err(cause) => Err(self.fail(cause)),
        }
    }

    fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        match self.try_step(action) {
            Ok((reward, terminated, truncated)) => Ok(Step {
                obs: self.obs.clone(),
                reward,
                terminated,
                truncated,
            }),
            Err(cause) => Err(self.fail(cause)),
        }
    }

    /// Gymnasium hides an env's internal state; this is the last observation.
    fn state(&self) -> Vec<f64> {
        self.obs.iter().map(|&v| v as f64).collect()
    }

    fn set_state(&mut self, _state: &[f64]) -> Result<Vec<f32>, EnvError> {
        Err(EnvError::Failed {
            env: self.name.to_string(),
            why: "a Gymnasium env cannot be put in a given state through the bridge".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    #[test]
    fn a_timeout_outside_its_range_or_not_a_number_is_refused_by_name() {
        assert_eq!(parse_timeout("2.5").ok(), Some(Duration::from_millis(2500)));
        assert_eq!(parse_timeout(" 60 ").ok(), Some(Duration::from_secs(60)));
        for bad in ["abc", "", "0", "-1", "1e7", "NaN", "inf"] {
            let why = parse_timeout(bad).expect_err(bad);
            assert!(
                why.to_string()
                    .starts_with(&format!("TRAINER_GYM_TIMEOUT={bad:?}"))
                    && why.to_string().contains("0.001 to 1000000"),
                "{why}"
            );
        }
    }

    /// A child running `code` instead of the bridge.
    fn fake(code: &str, timeout_s: f64) -> Result<Bridge, BridgeError> {
        let mut command = Command::new(python());
        command.arg("-c").arg(code);
        Bridge::spawn_command(command, Duration::from_secs_f64(timeout_s))
    }

    const HEADER: &str = r#"
import json, struct, sys, time
out = sys.stdout.buffer
h = json.dumps({"id": "Fake-v0", "n_actions": 2, "action_start": 0, "obs_shape": [1], "obs_dtype": "f32",
                "low": [-1.0], "high": [1.0], "reward_threshold": None, "max_episode_steps": 10}).encode()
out.write(b"TRB1" + struct.pack("<I", len(h)) + h); out.flush()
"#;

    fn env_of(bridge: Bridge) -> GymEnv {
        GymEnv::with_bridge("gym:Fake-v0", bridge, 0)
    }

    #[test]
    fn a_child_that_dies_names_the_env_its_exit_and_its_last_words() {
        let code = format!(
            "{HEADER}\nsys.stdin.buffer.read(9)\nprint('boom: the env broke', file=sys.stderr)\nsys.exit(3)"
        );
        let mut env = env_of(fake(&code, 10.0).expect("header"));
        let message = env.reset().expect_err("the child died").to_string();
        assert!(
            message.starts_with("env gym:Fake-v0: the Python child process exited"),
            "{message}"
        );
        assert!(message.contains("exit status: 3"), "{message}");
        assert!(message.contains("boom: the env broke"), "{message}");
        assert!(!message.contains('\n'));
        let later = env.step(0).expect_err("a stopped env").to_string();
        assert!(later.ends_with("the child process was stopped"), "{later}");
    }

    #[test]
    fn a_hung_child_times_out() {
        let code = format!("{HEADER}\nsys.stdin.buffer.read(9)\ntime.sleep(30)");
        let bridge = fake(&code, 10.0).expect("header");
        let mut env = env_of(bridge.with_reply_timeout(Duration::from_millis(500)));
        let started = std::time::Instant::now();
        let message = env.step(0).expect_err("hung").to_string();
        assert!(message.contains("no reply within 0.5 s"), "{message}");
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "waited {:?}",
            started.elapsed()
        );
    }

    #[test]
    fn malformed_replies_and_headers_are_refused() {
        let bad_status = format!(
            "{HEADER}\nsys.stdin.buffer.read(9)\nout.write(b'\\x07' + bytes(20)); out.flush()\ntime.sleep(5)"
        );
        let mut env = env_of(fake(&bad_status, 10.0).expect("header"));
        let message = env.reset().expect_err("bad status").to_string();
        assert!(message.contains("status byte 0x07"), "{message}");

        let bad_flag = format!(
            "{HEADER}\nsys.stdin.buffer.read(9)\nout.write(struct.pack('<BdBB', 0, 1.0, 9, 0) + bytes(4)); out.flush()\ntime.sleep(5)"
        );
        let mut env = env_of(fake(&bad_flag, 10.0).expect("header"));
        let message = env.step(1).expect_err("bad flag").to_string();
        assert!(message.contains("flag byte 9"), "{message}");

        let not_a_bridge = fake(
            "import sys; sys.stdout.write('hello world\\n'); sys.stdout.flush()",
            10.0,
        );
        let message = not_a_bridge.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(message.contains("not the bridge's protocol"), "{message}");

        let refused = fake(
            "import struct, sys; m = b'no such env'; sys.stdout.buffer.write(b'TRBE' + struct.pack('<I', len(m)) + m)",
            10.0,
        );
        assert_eq!(
            refused.err().map(|e| e.to_string()).as_deref(),
            Some("no such env")
        );

        let huge = fake(
            &HEADER.replace(
                r#""obs_shape": [1]"#,
                r#""obs_shape": [4000000000, 4000000000, 3]"#,
            ),
            10.0,
        );
        let message = huge.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(
            message.contains("claiming observations of shape [4000000000, 4000000000, 3]"),
            "{message}"
        );
    }

    #[test]
    fn an_error_gymnasium_raises_is_reported_and_the_child_is_stopped() {
        let code = format!(
            "{HEADER}\nsys.stdin.buffer.read(9)\nm = b'ValueError: bad action'\nout.write(b'\\x01' + struct.pack('<I', len(m)) + m); out.flush()\ntime.sleep(5)"
        );
        let mut env = env_of(fake(&code, 10.0).expect("header"));
        let message = env.step(1).expect_err("raised").to_string();
        assert_eq!(
            message,
            "env gym:Fake-v0: Gymnasium raised ValueError: bad action"
        );
        assert!(env.bridge.is_none());
    }
}
