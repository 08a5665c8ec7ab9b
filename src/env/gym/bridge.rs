//! The bridge's wire protocol: one Python child process, its pipes, and
//! the fixed-size binary requests and replies it answers (see `super` for
//! the message layout). Everything the child can do wrong (exit, hang,
//! send what is not a reply) is a [`BridgeError`]; `GymEnv` names its env
//! around it.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::GymSpec;

/// The child's program, handed to `python -c`.
const BRIDGE_PY: &str = include_str!("gym_bridge.py");
/// How long a read spins before it sleeps (see `Bridge::wait_readable`).
const SPIN: Duration = Duration::from_micros(200);

/// Why the child process cannot answer, in one line.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("cannot start the Python child process: {cause} (Python: {})", python.display())]
    StartPython { python: PathBuf, cause: std::io::Error },
    #[error("cannot start the child process: {0}")]
    Start(std::io::Error),
    #[error("the child process has no pipes")]
    NoPipes,
    #[error("no reply within {} s (TRAINER_GYM_TIMEOUT); the child seems hung", .0.as_secs_f64())]
    Hung(Duration),
    #[error("cannot wait for the child: {0}")]
    Wait(std::io::Error),
    #[error("cannot read from the child: {0}")]
    Read(std::io::Error),
    #[error("the Python child process {}{}", died(status), last_line(said))]
    Died {
        status: Option<ExitStatus>,
        said: Option<String>,
    },
    /// What the child sent is not a reply of the protocol.
    #[error("{0}; not the bridge's protocol")]
    Protocol(String),
    /// The child refused at start-up (no such env, a space trainer cannot read).
    #[error("{0}")]
    Refused(String),
    /// Gymnasium raised while resetting or stepping.
    #[error("Gymnasium raised {0}")]
    Raised(String),
    #[error("the child process was stopped")]
    Stopped,
    #[error("TRAINER_GYM_TIMEOUT={0:?}: expected seconds from 0.001 to 1000000 (unset: 60 s)")]
    TimeoutSetting(String),
    #[error("a Gymnasium id such as gym:LunarLander-v3 or gym:ALE/Pong-v5")]
    NotAnId,
    /// A space trainer cannot read.
    #[error("{0}")]
    Spaces(String),
    #[error("the env registry was poisoned")]
    Poisoned,
}

fn died(status: &Option<ExitStatus>) -> String {
    match status {
        Some(s) => format!("exited ({s})"),
        None => "closed its output".to_string(),
    }
}

fn last_line(said: &Option<String>) -> String {
    said.as_ref()
        .map(|l| format!("; its last line on stderr: {l}"))
        .unwrap_or_default()
}

/// One child process and its pipes.
pub struct Bridge {
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    /// The last lines the child wrote to stderr, for error messages.
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
    pub spec: GymSpec,
    timeout: Duration,
}

impl Bridge {
    /// Starts `python -c BRIDGE_PY id` (with `vector`, `python -c
    /// BRIDGE_PY id n`: n copies as one Gymnasium vector env) and reads its header.
    pub fn spawn(
        python: &Path,
        id: &str,
        vector: Option<usize>,
        timeout: Duration,
    ) -> Result<Self, BridgeError> {
        let mut command = Command::new(python);
        command.arg("-c").arg(BRIDGE_PY).arg(id);
        if let Some(n) = vector {
            command.arg(n.to_string());
        }
        Self::spawn_command(command, timeout).map_err(|e| match e {
            BridgeError::Start(cause) => BridgeError::StartPython {
                python: python.to_path_buf(),
                cause,
            },
            other => other,
        })
    }

    /// Starts `command` as a child that speaks the bridge's protocol.
    pub fn spawn_command(mut command: Command, timeout: Duration) -> Result<Self, BridgeError> {
        let mut child = command
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(BridgeError::Start)?;
        let (Some(stdin), Some(stdout), Some(stderr)) =
            (child.stdin.take(), child.stdout.take(), child.stderr.take())
        else {
            return Err(BridgeError::NoPipes);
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
                num_envs: 1,
            },
            timeout,
        };
        let mut head = [0u8; 8];
        bridge.read_exact(&mut head)?;
        if &head[..4] != b"TRB1" && &head[..4] != b"TRBE" {
            return Err(BridgeError::Protocol(format!(
                "sent {:?} where the bridge's header was expected",
                String::from_utf8_lossy(&head[..4])
            )));
        }
        let len = u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize;
        if len > 1 << 24 {
            return Err(BridgeError::Protocol(format!("sent a header of {len} bytes")));
        }
        let mut body = vec![0u8; len];
        bridge.read_exact(&mut body)?;
        match &head[..4] {
            b"TRB1" => {
                bridge.spec = serde_json::from_slice(&body).map_err(|e| {
                    BridgeError::Protocol(format!("sent a header that is not the bridge's: {e}"))
                })?;
                // The shape is the child's claim: bounded before anything is
                // allocated for it (2^26 values is a 4 096 × 4 096 colour image).
                let shape = &bridge.spec.obs_shape;
                let values = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
                if shape.is_empty() || values.is_none_or(|n| n == 0 || n > 1 << 26) {
                    return Err(BridgeError::Refused(format!(
                        "sent a header claiming observations of shape {shape:?}; trainer reads 1 to 2^26 values an observation"
                    )));
                }
                Ok(bridge)
            }
            _ => Err(BridgeError::Refused(String::from_utf8_lossy(&body).into_owned())),
        }
    }

    /// The same bridge, its replies awaited at most `timeout` from now on:
    /// a test's hung child, whose header came within the usual wait (a
    /// Python start can take longer than the short wait on a busy machine).
    #[cfg(test)]
    pub fn with_reply_timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// Waits until the child's stdout has bytes (or it closed), at most the
    /// timeout. A reply usually comes within tens of microseconds, sooner
    /// than the scheduler would wake a sleeping reader, so the wait first
    /// spins (non-blocking polls) for up to [`SPIN`], then sleeps in `poll`.
    fn wait_readable(&self) -> Result<(), BridgeError> {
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
                    return Err(BridgeError::Hung(self.timeout));
                }
                n if n > 0 => return Ok(()),
                _ if std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted => continue,
                _ => {
                    return Err(BridgeError::Wait(std::io::Error::last_os_error()));
                }
            }
        }
    }

    pub fn read_exact(&mut self, buf: &mut [u8]) -> Result<(), BridgeError> {
        let mut filled = 0;
        while filled < buf.len() {
            self.wait_readable()?;
            match self.stdout.read(&mut buf[filled..]) {
                Ok(0) => return Err(self.died()),
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(BridgeError::Read(e)),
            }
        }
        Ok(())
    }

    /// Why the child stopped answering: its exit status and last words.
    fn died(&mut self) -> BridgeError {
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
            .map(|l| l.trim().to_string());
        BridgeError::Died { status, said }
    }

    pub fn request(&mut self, op: u8, arg: u64) -> Result<(), BridgeError> {
        self.request_with(op, arg, &[])
    }

    /// A request followed by `body` (a vector step's actions), in one write.
    pub fn request_with(&mut self, op: u8, arg: u64, body: &[u8]) -> Result<(), BridgeError> {
        let mut msg = Vec::with_capacity(9 + body.len());
        msg.push(op);
        msg.extend_from_slice(&arg.to_le_bytes());
        msg.extend_from_slice(body);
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
    pub fn status(&mut self) -> Result<(), BridgeError> {
        let mut status = [0u8; 1];
        self.read_exact(&mut status)?;
        match status[0] {
            0 => Ok(()),
            1 => {
                let mut len = [0u8; 4];
                self.read_exact(&mut len)?;
                let len = u32::from_le_bytes(len) as usize;
                if len > 1 << 20 {
                    return Err(BridgeError::Protocol(format!("sent an error of {len} bytes")));
                }
                let mut text = vec![0u8; len];
                self.read_exact(&mut text)?;
                Err(BridgeError::Raised(String::from_utf8_lossy(&text).into_owned()))
            }
            other => Err(BridgeError::Protocol(format!(
                "sent status byte {other:#04x} (0 or 1 expected)"
            ))),
        }
    }

    /// Reads one observation into `obs` (f32 values, images as grey levels 0–255).
    pub fn read_obs(&mut self, raw: &mut Vec<u8>, obs: &mut Vec<f32>) -> Result<(), BridgeError> {
        self.read_rows(1, raw, obs)
    }

    /// Reads `count` observations, one after the other, into `obs`.
    pub fn read_rows(
        &mut self,
        count: usize,
        raw: &mut Vec<u8>,
        obs: &mut Vec<f32>,
    ) -> Result<(), BridgeError> {
        raw.resize(count * self.spec.obs_bytes(), 0);
        let mut bytes = std::mem::take(raw);
        let read = self.read_exact(&mut bytes);
        *raw = bytes;
        read?;
        obs.clear();
        if self.spec.is_image() || self.spec.is_planes() {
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
