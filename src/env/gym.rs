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
//! `scripts/gym-packages` installs Gymnasium and the envs' extras), else
//! `python3` on the `PATH`. Seeds pass through as Gymnasium intends: the
//! first reset is `reset(seed=seed)`, later ones `reset()`.
//!
//! The child can fail as nothing in this process can: it may exit, hang or
//! send what is not a reply. Each read waits at most `TRAINER_GYM_TIMEOUT`
//! seconds (default 60); a failure turns the env into a stopped one whose
//! [`Env::take_error`] names the env and what happened (with the child's last
//! line on stderr), and the training loop stops there with its checkpoints.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use serde::Deserialize;

use super::{Env, EnvError, Step};

/// The child's program, handed to `python -c`.
const BRIDGE_PY: &str = include_str!("gym_bridge.py");
/// How long a read spins before it sleeps (see `Bridge::wait_readable`).
const SPIN: Duration = Duration::from_micros(200);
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
    /// `f32` (a vector) or `u8` (an image, `[height, width]` or `[height, width, channels]`).
    pub obs_dtype: String,
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    pub reward_threshold: Option<f64>,
    pub max_episode_steps: Option<usize>,
}

impl GymSpec {
    /// The observation is an image (it goes through the pixel pipeline).
    pub fn is_image(&self) -> bool {
        self.obs_dtype == "u8"
    }

    /// Numbers in one observation.
    pub fn obs_len(&self) -> usize {
        self.obs_shape.iter().product()
    }

    /// Bytes of one observation on the pipe.
    fn obs_bytes(&self) -> usize {
        self.obs_len() * if self.is_image() { 1 } else { 4 }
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

/// Specs seen in this process, by Gymnasium id, so that a name read many
/// times (config file, `--set`, a run folder) starts one probe.
fn specs() -> &'static Mutex<HashMap<String, (&'static str, &'static GymSpec)>> {
    static SPECS: OnceLock<Mutex<HashMap<String, (&'static str, &'static GymSpec)>>> = OnceLock::new();
    SPECS.get_or_init(Default::default)
}

/// Starts the env once to learn its spaces (or why it cannot run) and
/// returns trainer's name for it, kept for the rest of the process.
pub fn probe(id: &str) -> Result<&'static str, String> {
    let mut known = specs()
        .lock()
        .map_err(|_| "the env registry was poisoned".to_string())?;
    if let Some((name, _)) = known.get(id) {
        return Ok(name);
    }
    if id.is_empty() || id.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err("a Gymnasium id such as gym:LunarLander-v3 or gym:ALE/Pong-v5".into());
    }
    let bridge = Bridge::spawn(&python(), id, timeout()?)?;
    let spec = bridge.spec.clone();
    if spec.n_actions == 0 {
        return Err("its action space has no actions".into());
    }

    if !spec.is_image() && (spec.low.len() != spec.obs_len() || spec.high.len() != spec.obs_len()) {
        return Err("its header's bounds do not match its observation shape".into());
    }
    if spec.is_image() && spec.image_dims().is_none_or(|(_, _, c)| c != 1 && c != 3) {
        return Err(format!(
            "its image observations have shape {:?}; trainer reads [height, width] or [height, width, 1 or 3]",
            spec.obs_shape
        ));
    }
    drop(bridge);
    let name: &'static str = Box::leak(name_of(id).into_boxed_str());
    let spec: &'static GymSpec = Box::leak(Box::new(spec));
    known.insert(id.to_string(), (name, spec));
    Ok(name)
}

/// The spec of a name [`probe`] returned.
pub fn spec(name: &str) -> Option<&'static GymSpec> {
    let id = name.strip_prefix("gym:")?;
    specs().lock().ok()?.get(id).map(|(_, spec)| *spec)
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
fn timeout() -> Result<Duration, String> {
    match std::env::var_os("TRAINER_GYM_TIMEOUT") {
        Some(raw) if !raw.to_string_lossy().trim().is_empty() => parse_timeout(&raw.to_string_lossy()),
        _ => Ok(Duration::from_secs_f64(DEFAULT_TIMEOUT_S)),
    }
}

/// A `TRAINER_GYM_TIMEOUT` value in seconds.
fn parse_timeout(raw: &str) -> Result<Duration, String> {
    match raw.trim().parse::<f64>() {
        Ok(secs) if (0.001..=1e6).contains(&secs) => Ok(Duration::from_secs_f64(secs)),
        _ => Err(format!(
            "TRAINER_GYM_TIMEOUT={raw:?}: expected seconds from 0.001 to 1000000 (unset: {DEFAULT_TIMEOUT_S} s)"
        )),
    }
}

/// One child process and its pipes.
struct Bridge {
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    /// The last lines the child wrote to stderr, for error messages.
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    spec: GymSpec,
    timeout: Duration,
}

impl Bridge {
    /// Starts `python -c BRIDGE_PY id` and reads its header.
    fn spawn(python: &std::path::Path, id: &str, timeout: Duration) -> Result<Self, String> {
        let mut command = Command::new(python);
        command.arg("-c").arg(BRIDGE_PY).arg(id);
        Self::spawn_command(command, timeout).map_err(|why| format!("{why} (Python: {})", python.display()))
    }

    /// Starts `command` as a child that speaks the bridge's protocol.
    fn spawn_command(mut command: Command, timeout: Duration) -> Result<Self, String> {
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot start the Python child process: {e}"))?;
        let (Some(stdin), Some(stdout), Some(stderr)) =
            (child.stdin.take(), child.stdout.take(), child.stderr.take())
        else {
            return Err("the child process has no pipes".into());
        };
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr_tail);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                if let Ok(mut tail) = tail.lock() {
                    if tail.len() == 8 {
                        tail.pop_front();
                    }
                    tail.push_back(line);
                }
            }
        });
        let mut bridge = Self {
            child,
            stdin,
            stdout,
            stderr_tail,
            spec: GymSpec {
                id: String::new(),
                n_actions: 0,
                action_start: 0,
                obs_shape: Vec::new(),
                obs_dtype: String::new(),
                low: Vec::new(),
                high: Vec::new(),
                reward_threshold: None,
                max_episode_steps: None,
            },
            timeout,
        };
        let mut head = [0u8; 8];
        bridge.read_exact(&mut head)?;
        if &head[..4] != b"TRB1" && &head[..4] != b"TRBE" {
            return Err(format!(
                "sent {:?} where the bridge's header was expected; not the bridge's protocol",
                String::from_utf8_lossy(&head[..4])
            ));
        }
        let len = u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize;
        if len > 1 << 24 {
            return Err(format!("sent a header of {len} bytes; not the bridge's protocol"));
        }
        let mut body = vec![0u8; len];
        bridge.read_exact(&mut body)?;
        match &head[..4] {
            b"TRB1" => {
                bridge.spec = serde_json::from_slice(&body)
                    .map_err(|e| format!("sent a header that is not the bridge's: {e}"))?;
                // The shape is the child's claim: bounded before anything is
                // allocated for it (2^26 values is a 4 096 × 4 096 colour image).
                let shape = &bridge.spec.obs_shape;
                let values = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
                if shape.is_empty() || values.is_none_or(|n| n == 0 || n > 1 << 26) {
                    return Err(format!(
                        "sent a header claiming observations of shape {shape:?}; trainer reads 1 to 2^26 values an observation"
                    ));
                }
                Ok(bridge)
            }
            _ => Err(String::from_utf8_lossy(&body).into_owned()),
        }
    }

    /// Waits until the child's stdout has bytes (or it closed), at most the
    /// timeout. A reply usually comes within tens of microseconds, sooner
    /// than the scheduler would wake a sleeping reader, so the wait first
    /// spins (non-blocking polls) for up to [`SPIN`], then sleeps in `poll`.
    fn wait_readable(&self) -> Result<(), String> {
        let ms = self.timeout.as_millis().clamp(1, i32::MAX as u128) as i32;
        let spin_until = std::time::Instant::now() + SPIN;
        loop {
            let mut fd = libc::pollfd {
                fd: self.stdout.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, owned by this frame, for the call's duration.
            if unsafe { libc::poll(&mut fd, 1, 0) } > 0 {
                return Ok(());
            }
            if std::time::Instant::now() >= spin_until {
                break;
            }
            std::hint::spin_loop();
        }
        loop {
            let mut fd = libc::pollfd {
                fd: self.stdout.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, owned by this frame, for the call's duration.
            let ready = unsafe { libc::poll(&mut fd, 1, ms) };
            match ready {
                0 => {
                    return Err(format!(
                        "no reply within {} s (TRAINER_GYM_TIMEOUT); the child seems hung",
                        self.timeout.as_secs_f64()
                    ));
                }
                n if n > 0 => return Ok(()),
                _ if std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted => continue,
                _ => {
                    return Err(format!(
                        "cannot wait for the child: {}",
                        std::io::Error::last_os_error()
                    ));
                }
            }
        }
    }

    fn read_exact(&mut self, buf: &mut [u8]) -> Result<(), String> {
        let mut filled = 0;
        while filled < buf.len() {
            self.wait_readable()?;
            match self.stdout.read(&mut buf[filled..]) {
                Ok(0) => return Err(self.died()),
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(format!("cannot read from the child: {e}")),
            }
        }
        Ok(())
    }

    /// Why the child stopped answering: its exit status and last words.
    fn died(&mut self) -> String {
        let mut status = None;
        for _ in 0..50 {
            if let Ok(Some(s)) = self.child.try_wait() {
                status = Some(s);
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // Let the stderr reader catch the last line.
        std::thread::sleep(Duration::from_millis(20));
        let said = self
            .stderr_tail
            .lock()
            .ok()
            .and_then(|t| t.iter().rev().find(|l| !l.trim().is_empty()).cloned())
            .map(|l| format!("; its last line on stderr: {}", l.trim()))
            .unwrap_or_default();
        match status {
            Some(s) => format!("the Python child process exited ({s}){said}"),
            None => format!("the Python child process closed its output{said}"),
        }
    }

    fn request(&mut self, op: u8, arg: u64) -> Result<(), String> {
        let mut msg = [0u8; 9];
        msg[0] = op;
        msg[1..].copy_from_slice(&arg.to_le_bytes());
        if self
            .stdin
            .write_all(&msg)
            .and_then(|_| self.stdin.flush())
            .is_err()
        {
            return Err(self.died());
        }
        Ok(())
    }

    /// Reads a status byte; an error reply's message becomes the error.
    fn status(&mut self) -> Result<(), String> {
        let mut status = [0u8; 1];
        self.read_exact(&mut status)?;
        match status[0] {
            0 => Ok(()),
            1 => {
                let mut len = [0u8; 4];
                self.read_exact(&mut len)?;
                let len = u32::from_le_bytes(len) as usize;
                if len > 1 << 20 {
                    return Err(format!("sent an error of {len} bytes; not the bridge's protocol"));
                }
                let mut text = vec![0u8; len];
                self.read_exact(&mut text)?;
                Err(format!("Gymnasium raised {}", String::from_utf8_lossy(&text)))
            }
            other => Err(format!(
                "sent status byte {other:#04x} (0 or 1 expected); not the bridge's protocol"
            )),
        }
    }

    /// Reads one observation into `obs` (f32 values, images as grey levels 0–255).
    fn read_obs(&mut self, raw: &mut Vec<u8>, obs: &mut Vec<f32>) -> Result<(), String> {
        raw.resize(self.spec.obs_bytes(), 0);
        let mut bytes = std::mem::take(raw);
        let read = self.read_exact(&mut bytes);
        *raw = bytes;
        read?;
        obs.clear();
        if self.spec.is_image() {
            obs.extend(raw.iter().map(|&b| b as f32));
        } else {
            obs.extend(
                raw.chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            );
        }
        Ok(())
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.request(b'Q', 0);
        for _ in 0..20 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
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
    error: Option<EnvError>,
}

impl GymEnv {
    /// Starts the child for `name` (as [`probe`] returned it), its first
    /// reset seeded with `seed`.
    pub fn new(name: &'static str, seed: u64) -> Result<Self, EnvError> {
        let id = name.strip_prefix("gym:").unwrap_or(name);
        let failed = |why: String| EnvError::Failed {
            env: name.to_string(),
            why,
        };
        let bridge = Bridge::spawn(&python(), id, timeout().map_err(failed)?).map_err(failed)?;
        Ok(Self::with_bridge(name, bridge, seed))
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
            error: None,
        }
    }

    /// The unwrapped Gymnasium env's `state` attribute, in f64 (classic
    /// control keeps its dynamics' state there); empty when it has none.
    /// [`Env::state`] cannot ask the child (it takes `&self`), so this is apart.
    pub fn internal_state(&mut self) -> Result<Vec<f64>, EnvError> {
        let read = |bridge: &mut Bridge| -> Result<Vec<f64>, String> {
            bridge.request(b'G', 0)?;
            bridge.status()?;
            let mut len = [0u8; 4];
            bridge.read_exact(&mut len)?;
            let len = u32::from_le_bytes(len) as usize;
            if len > 1 << 20 {
                return Err(format!("sent a state of {len} values; not the bridge's protocol"));
            }
            let mut raw = vec![0u8; len * 8];
            bridge.read_exact(&mut raw)?;
            Ok(raw
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
                .collect())
        };
        let result = match self.bridge.as_mut() {
            Some(bridge) => read(bridge),
            None => Err("the child process was stopped".into()),
        };
        result.map_err(|why| {
            self.fail(why);
            self.error.take().unwrap_or(EnvError::Failed {
                env: self.name.to_string(),
                why: "failed".into(),
            })
        })
    }

    /// Notes the first failure and stops the child; later calls return placeholders.
    fn fail(&mut self, why: String) {
        if self.error.is_none() {
            self.error = Some(EnvError::Failed {
                env: self.name.to_string(),
                why,
            });
        }
        self.bridge = None;
    }

    fn placeholder(&self) -> Vec<f32> {
        vec![0.0; self.spec.obs_len()]
    }

    fn try_reset(&mut self) -> Result<(), String> {
        let bridge = self.bridge.as_mut().ok_or("the child process was stopped")?;
        if self.seeded {
            bridge.request(b'r', 0)?;
        } else {
            bridge.request(b'R', self.seed)?;
            self.seeded = true;
        }
        bridge.status()?;
        bridge.read_obs(&mut self.raw, &mut self.obs)
    }

    fn try_step(&mut self, action: usize) -> Result<(f64, bool, bool), String> {
        let bridge = self.bridge.as_mut().ok_or("the child process was stopped")?;
        bridge.request(b'S', action as u64)?;
        bridge.status()?;
        let mut head = [0u8; 10];
        bridge.read_exact(&mut head)?;
        let reward = f64::from_le_bytes([
            head[0], head[1], head[2], head[3], head[4], head[5], head[6], head[7],
        ]);
        let flag = |b: u8| match b {
            0 => Ok(false),
            1 => Ok(true),
            other => Err(format!(
                "sent flag byte {other} (0 or 1 expected); not the bridge's protocol"
            )),
        };
        let (terminated, truncated) = (flag(head[8])?, flag(head[9])?);
        bridge.read_obs(&mut self.raw, &mut self.obs)?;
        if !reward.is_finite() {
            return Err(format!(
                "returned reward {reward}; trainer learns from finite rewards"
            ));
        }
        Ok((reward, terminated, truncated))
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
        self.spec
            .low
            .iter()
            .zip(&self.spec.high)
            .map(|(&lo, &hi)| [lo.max(-1e9), hi.min(1e9)])
            .collect()
    }

    fn reset(&mut self) -> Vec<f32> {
        match self.try_reset() {
            Ok(()) => self.obs.clone(),
            Err(why) => {
                self.fail(why);
                self.placeholder()
            }
        }
    }

    fn step(&mut self, action: usize) -> Step {
        match self.try_step(action) {
            Ok((reward, terminated, truncated)) => Step {
                obs: self.obs.clone(),
                reward,
                terminated,
                truncated,
            },
            Err(why) => {
                self.fail(why);
                Step {
                    obs: self.placeholder(),
                    reward: 0.0,
                    terminated: false,
                    truncated: true,
                }
            }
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

    fn take_error(&mut self) -> Option<EnvError> {
        self.error.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_timeout_outside_its_range_or_not_a_number_is_refused_by_name() {
        assert_eq!(parse_timeout("2.5"), Ok(Duration::from_millis(2500)));
        assert_eq!(parse_timeout(" 60 "), Ok(Duration::from_secs(60)));
        for bad in ["abc", "", "0", "-1", "1e7", "NaN", "inf"] {
            let why = parse_timeout(bad).expect_err(bad);
            assert!(
                why.starts_with(&format!("TRAINER_GYM_TIMEOUT={bad:?}")) && why.contains("0.001 to 1000000"),
                "{why}"
            );
        }
    }

    /// A child running `code` instead of the bridge.
    fn fake(code: &str, timeout_s: f64) -> Result<Bridge, String> {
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
        let obs = env.reset();
        assert_eq!(obs, vec![0.0], "a placeholder observation");
        let message = env.take_error().expect("an error").to_string();
        assert!(
            message.starts_with("env gym:Fake-v0: the Python child process exited"),
            "{message}"
        );
        assert!(message.contains("exit status: 3"), "{message}");
        assert!(message.contains("boom: the env broke"), "{message}");
        assert!(!message.contains('\n'));
        assert!(env.take_error().is_none(), "reported once");
        assert!(env.step(0).truncated, "a stopped env ends the episode");
    }

    #[test]
    fn a_hung_child_times_out() {
        let code = format!("{HEADER}\nsys.stdin.buffer.read(9)\ntime.sleep(30)");
        let mut env = env_of(fake(&code, 0.5).expect("header"));
        let started = std::time::Instant::now();
        env.step(0);
        let message = env.take_error().expect("an error").to_string();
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
        env.reset();
        let message = env.take_error().expect("an error").to_string();
        assert!(message.contains("status byte 0x07"), "{message}");

        let bad_flag = format!(
            "{HEADER}\nsys.stdin.buffer.read(9)\nout.write(struct.pack('<BdBB', 0, 1.0, 9, 0) + bytes(4)); out.flush()\ntime.sleep(5)"
        );
        let mut env = env_of(fake(&bad_flag, 10.0).expect("header"));
        env.step(1);
        let message = env.take_error().expect("an error").to_string();
        assert!(message.contains("flag byte 9"), "{message}");

        let not_a_bridge = fake(
            "import sys; sys.stdout.write('hello world\\n'); sys.stdout.flush()",
            10.0,
        );
        let message = not_a_bridge.err().unwrap_or_default();
        assert!(message.contains("not the bridge's protocol"), "{message}");

        let refused = fake(
            "import struct, sys; m = b'no such env'; sys.stdout.buffer.write(b'TRBE' + struct.pack('<I', len(m)) + m)",
            10.0,
        );
        assert_eq!(refused.err().as_deref(), Some("no such env"));

        let huge = fake(
            &HEADER.replace(
                r#""obs_shape": [1]"#,
                r#""obs_shape": [4000000000, 4000000000, 3]"#,
            ),
            10.0,
        );
        let message = huge.err().unwrap_or_default();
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
        env.step(1);
        let message = env.take_error().expect("an error").to_string();
        assert_eq!(
            message,
            "env gym:Fake-v0: Gymnasium raised ValueError: bad action"
        );
        assert!(env.bridge.is_none());
    }
}
