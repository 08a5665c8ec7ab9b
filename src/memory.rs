//! What a run will allocate, estimated from its config and checked against
//! the memory this machine has free, before anything is allocated: a
//! `buffer_size` of 10^14 is a one-line error naming the key, not an abort
//! inside the allocator minutes later.
//!
//! The estimates are upper-bound sketches (each replay slot, each weight
//! with its copies, each batch's activations), not an accounting to the
//! byte; they only have to tell "fits" from "cannot possibly fit".

use crate::config::{Config, Network};
use crate::error::{Error, Result};

/// One thing a run allocates, and the key that sizes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Need {
    /// The key (or flag) to name in a message, with its value: `buffer_size = 1000000`.
    pub setting: String,
    /// What it is for: `the replay buffer`.
    pub what: &'static str,
    pub bytes: f64,
}

/// The bytes of free memory: Linux's `MemAvailable`; `None` where it
/// cannot be read (then nothing is refused).
pub fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// Refuses the first need (or all of them together) that is larger than
/// `available`, in one line.
pub fn check(needs: &[Need], available: Option<f64>) -> Result<()> {
    let Some(free) = available else { return Ok(()) };
    if let Some(n) = needs.iter().find(|n| n.bytes > free) {
        return Err(Error::Input(format!(
            "{} needs about {} for {}, more than the {} of memory free here",
            n.setting,
            human(n.bytes),
            n.what,
            human(free)
        )));
    }
    let total: f64 = needs.iter().map(|n| n.bytes).sum();
    if total > free {
        let settings: Vec<&str> = needs.iter().map(|n| n.setting.as_str()).collect();
        return Err(Error::Input(format!(
            "{} together need about {}, more than the {} of memory free here",
            settings.join(", "),
            human(total),
            human(free)
        )));
    }
    Ok(())
}

/// What a DQN/DDQN run allocates, for an env with `obs_dim` values (or
/// frames) and `n_actions` actions.
pub fn dqn_needs(cfg: &Config, obs_dim: usize, n_actions: usize) -> Vec<Need> {
    let dqn = &cfg.dqn;
    let buffer = dqn.buffer_size as f64;
    let replay = if let Some((_, frame)) = crate::replay::frame_layout(cfg) {
        // One u8 frame a transition plus its action, reward, flags and episode start.
        buffer * (frame as f64 + 32.0)
    } else {
        // obs and next_obs as f32, action i64, reward and terminated f32, episode_over.
        buffer * (8.0 * obs_dim as f64 + 17.0)
    };
    // Prioritised replay's sum-tree: two f64 a leaf, leaves rounded up to a power of two.
    let tree = if cfg.rainbow.prioritized() {
        16.0 * (dqn.buffer_size.max(1).next_power_of_two() as f64)
    } else {
        0.0
    };
    let replay = replay + tree;
    let (params, widest) = parameters(cfg, obs_dim, n_actions);
    let batch = dqn.batch_size as f64;
    // Online, target and best nets, the gradient, Adam's two moments and
    // the flat copies the optimiser keeps: about eight copies of each weight.
    let networks = params * 4.0 * 8.0;
    // obs and next_obs of a batch, and each layer's activations kept for the
    // backward pass (online and target forwards).
    let batch_bytes = batch * (8.0 * obs_dim as f64 + 4.0 * 4.0 * widest);
    vec![
        Need {
            setting: format!("buffer_size = {}", dqn.buffer_size),
            what: "the replay buffer",
            bytes: replay,
        },
        Need {
            setting: match dqn.network {
                Network::Mlp => format!("hidden = {:?}", dqn.hidden),
                Network::Minatar => format!("network = 'minatar' on {}'s planes", cfg.common.env),
                net => {
                    let p = &cfg.pixels;
                    let width = match p.frame_width {
                        0 => String::new(),
                        w => format!(", frame_width = {w}"),
                    };
                    format!(
                        "network = '{}' on frame_size = {}{width}",
                        net.name(),
                        p.frame_size
                    )
                }
            },
            what: "the networks and their optimiser state",
            bytes: networks,
        },
        Need {
            setting: format!("batch_size = {} (layers up to {widest} wide)", dqn.batch_size),
            what: "one batch and its activations",
            bytes: batch_bytes,
        },
    ]
}

/// What `jobs` table learners at once allocate: each its table (one f64
/// per bin combination and action), the best table it keeps, and the three
/// copies a save makes on the way to the file (a tensor, the file's bytes,
/// the whole file).
pub fn table_needs(bins: &[usize], n_actions: usize, jobs: usize) -> Vec<Need> {
    let states: f64 = bins.iter().map(|&b| b as f64).product();
    let setting = match jobs {
        1 => format!("bins = {bins:?}"),
        _ => format!("bins = {bins:?} in {jobs} runs at once (--jobs)"),
    };
    vec![Need {
        setting,
        what: "the Q-tables and the best tables kept",
        bytes: 5.0 * 8.0 * states * n_actions as f64 * jobs as f64,
    }]
}

/// About the bytes of a DQN-family run's `checkpoints/resume.safetensors`
/// at the end of its budget: online and target weights with Adam's two
/// moments, and under `save_replay` two bytes for every action its envs
/// and its evaluation env are given, the priorities' tree and the last
/// observations.
pub fn resume_state_bytes(cfg: &Config, obs_dim: usize, n_actions: usize) -> f64 {
    let (params, _) = parameters(cfg, obs_dim, n_actions);
    let mut bytes = params * 4.0 * 4.0;
    if cfg.resumes_exactly() {
        let steps = cfg.common.total_timesteps as f64;
        let e = &cfg.eval;
        let evaluations = match e.eval_frequency {
            0 => 0.0,
            every => (steps / every as f64).ceil() + 1.0,
        };
        let eval_events = evaluations * e.eval_during_episodes as f64 * (e.eval_max_steps as f64 + 1.0);
        let tree = match cfg.rainbow.prioritized() {
            true => 16.0 * cfg.dqn.buffer_size.max(1).next_power_of_two() as f64,
            false => 0.0,
        };
        bytes += 2.0 * (steps + eval_events) + tree + 4.0 * (obs_dim * cfg.dqn.num_envs) as f64;
    }
    bytes
}

/// The bytes free to this user on the file system that holds `dir` (or
/// its nearest folder that exists); `None` where that cannot be read
/// (then nothing is refused).
pub fn free_disk_bytes(dir: &std::path::Path) -> Option<f64> {
    let existing = dir.ancestors().find(|d| d.as_os_str().is_empty() || d.is_dir())?;
    let existing = if existing.as_os_str().is_empty() {
        std::path::Path::new(".")
    } else {
        existing
    };
    let c_path = std::ffi::CString::new(existing.as_os_str().as_encoded_bytes()).ok()?;
    let mut stat = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: statvfs writes the struct it is given for a NUL-ended path.
    let rc = unsafe { libc::statvfs(c_path.as_ptr(), stat.as_mut_ptr()) };
    if rc != 0 {
        return None;
    }
    // SAFETY: statvfs returned 0, so it filled the struct.
    let stat = unsafe { stat.assume_init() };
    Some(stat.f_bavail as f64 * stat.f_frsize as f64)
}

/// Refuses a run (or `runs` runs) whose resume states would not fit in
/// `free` bytes: each is written beside the one it replaces, so twice its
/// size for a moment.
pub fn check_disk(
    cfg: &Config,
    bytes: f64,
    runs: usize,
    dir: &std::path::Path,
    free: Option<f64>,
) -> Result<()> {
    let Some(free) = free else { return Ok(()) };
    let needed = 2.0 * bytes * runs.max(1) as f64;
    if needed <= free {
        return Ok(());
    }
    let what = match runs {
        1 => "the run's resume state".to_string(),
        n => format!("the resume states of {n} runs"),
    };
    let fix = match cfg.dqn.save_replay {
        true => format!(
            "free some space, lower total_timesteps = {}, or set save_replay = false",
            cfg.common.total_timesteps
        ),
        false => "free some space, or choose another --run-dir".to_string(),
    };
    Err(Error::Input(format!(
        "{what} needs about {} in {} (written beside the one it replaces), more than the {} free there; {fix}",
        human(needed),
        dir.display(),
        human(free)
    )))
}

/// The network's weight count, and the widest layer's width.
fn parameters(cfg: &Config, obs_dim: usize, n_actions: usize) -> (f64, f64) {
    let p = &cfg.pixels;
    let (stack, height, width) = match cfg.common.env.planes() {
        Some((channels, rows, columns)) => (channels as f64, rows as f64, columns as f64),
        None => (p.frame_stack as f64, p.frame_size as f64, p.width() as f64),
    };
    let conv = |k: f64, s: f64, x: f64| ((x - k) / s).floor() + 1.0;
    let n = n_actions as f64;
    match cfg.dqn.network {
        Network::Mlp => {
            let hidden: Vec<f64> = cfg.dqn.hidden.iter().map(|&w| w as f64).collect();
            let widest = hidden
                .iter()
                .copied()
                .fold(obs_dim.max(n_actions) as f64, f64::max);
            let atoms = if cfg.rainbow.distributional {
                cfg.rainbow.n_atoms as f64
            } else {
                1.0
            };
            (dense(cfg, obs_dim as f64, &hidden, n), widest.max(n * atoms))
        }
        Network::Cnn2013 => {
            let side = |x: f64| conv(4.0, 2.0, conv(8.0, 4.0, x));
            let flat = 32.0 * side(height) * side(width);
            let params = 16.0 * stack * 64.0 + 32.0 * 16.0 * 16.0 + dense(cfg, flat, &[256.0], n);
            (params, stack * height * width)
        }
        Network::Nature => {
            let side = |x: f64| conv(3.0, 1.0, conv(4.0, 2.0, conv(8.0, 4.0, x)));
            let flat = 64.0 * side(height) * side(width);
            let params =
                32.0 * stack * 64.0 + 64.0 * 32.0 * 16.0 + 64.0 * 64.0 * 9.0 + dense(cfg, flat, &[512.0], n);
            (params, stack * height * width)
        }
        Network::Minatar => {
            let flat = 16.0 * conv(3.0, 1.0, height) * conv(3.0, 1.0, width);
            let params = 16.0 * stack * 9.0 + 16.0 + dense(cfg, flat, &[128.0], n);
            (params, flat.max(stack * height * width))
        }
    }
}

/// Weights and biases of the dense layers `input → hidden… → n` actions,
/// with the heads `cfg` asks for: dueling streams (the last hidden layer
/// twice, V's one output and A's n), C51's atoms per output, and noisy
/// layers' σ beside every μ.
fn dense(cfg: &Config, input: f64, hidden: &[f64], n: f64) -> f64 {
    let r = &cfg.rainbow;
    let atoms = if r.distributional { r.n_atoms as f64 } else { 1.0 };
    let layers = |widths: &[f64]| -> f64 { widths.windows(2).map(|w| w[0] * w[1] + w[1]).sum() };
    let widths: Vec<f64> = std::iter::once(input).chain(hidden.iter().copied()).collect();
    let params = if r.dueling {
        let shared = hidden.len().saturating_sub(1);
        let stream = |out: f64| {
            let w: Vec<f64> = widths[shared..]
                .iter()
                .copied()
                .chain(std::iter::once(out))
                .collect();
            layers(&w)
        };
        layers(&widths[..=shared]) + stream(atoms) + stream(n * atoms)
    } else {
        let w: Vec<f64> = widths.iter().copied().chain(std::iter::once(n * atoms)).collect();
        layers(&w)
    };
    if r.noisy { 2.0 * params } else { params }
}

/// Bytes as `512 B`, `3.2 MB`, `21.3 GB`, `3.6 PB`.
pub fn human(bytes: f64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut value = bytes;
    let mut unit = 0;
    while value >= 1000.0 && unit + 1 < units.len() {
        value /= 1000.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{value:.0} B")
    } else {
        format!("{value:.1} {}", units[unit])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(overrides: &[&str]) -> Config {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        crate::config::load(None, &o).expect("config")
    }

    #[test]
    fn resume_states_that_would_not_fit_on_the_disk_are_refused_in_one_line() {
        let c = cfg(&["total_timesteps=50000000"]);
        let bytes = resume_state_bytes(&c, 4, 2);
        assert!(bytes > 1e8, "two bytes an action: {bytes}");
        let off = resume_state_bytes(&cfg(&["total_timesteps=50000000", "save_replay=false"]), 4, 2);
        assert!(off < 1e6, "the weights alone: {off}");
        let dir = std::path::Path::new("/tmp/somewhere/new");
        assert!(check_disk(&c, bytes, 1, dir, Some(1e12)).is_ok());
        let e = check_disk(&c, bytes, 4, dir, Some(1e8)).unwrap_err().to_string();
        assert!(
            e.contains("resume states of 4 runs")
                && e.contains("save_replay = false")
                && e.contains("/tmp/somewhere/new")
                && !e.contains('\n'),
            "{e}"
        );
        assert!(
            free_disk_bytes(dir).is_some_and(|b| b > 0.0),
            "read from /tmp, the nearest folder there"
        );
    }

    #[test]
    fn the_default_run_fits_and_absurd_sizes_name_their_key() {
        let free = Some(8e9);
        assert!(check(&dqn_needs(&cfg(&[]), 4, 2), free).is_ok());
        let cases = [
            (
                vec!["buffer_size=100000000000000"],
                "buffer_size = 100000000000000 needs about 4.9 PB for the replay buffer, more than the 8.0 GB of memory free here",
            ),
            (
                vec!["hidden=[100000000]"],
                "hidden = [100000000] needs about 22.4 GB for the networks and their optimiser state",
            ),
            (
                vec!["buffer_size=1000000000", "batch_size=1000000000"],
                "buffer_size = 1000000000 needs about 49.0 GB",
            ),
            (
                vec!["buffer_size=100000000", "batch_size=100000000"],
                "batch_size = 100000000 (layers up to 64 wide) needs about 105.6 GB for one batch",
            ),
        ];
        for (set, want) in cases {
            let err = check(&dqn_needs(&cfg(&set), 4, 2), free)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default();
            assert!(err.starts_with(want), "{set:?}: got '{err}', want '{want}'");
        }
        let err = check(&table_needs(&[1000, 1000, 1000], 3, 1), free).err();
        assert!(
            err.map(|e| e.to_string())
                .unwrap_or_default()
                .starts_with("bins = [1000, 1000, 1000] needs about 120.0 GB for the Q-tables")
        );
        assert!(check(&table_needs(&[100, 100, 100], 3, 1), free).is_ok());
        assert!(
            check(&table_needs(&[100, 100, 100], 3, 1000), free).is_err(),
            "a thousand at once do not fit"
        );
        assert!(check(&dqn_needs(&cfg(&["buffer_size=100000000000000"]), 4, 2), None).is_ok());
    }

    #[test]
    fn parameter_counts_match_the_built_networks() {
        use crate::model::{InitRng, QNetwork};
        let pixels = include_str!("../configs/cartpole_pixels_ddqn.toml");
        for (base, set, obs_dim) in [
            (crate::config::DEFAULT_TOML, "hidden=[16, 64, 16]", 4),
            (crate::config::DEFAULT_TOML, "dueling=true", 4),
            (crate::config::DEFAULT_TOML, "algo=rainbow", 4),
            (crate::config::DEFAULT_TOML, "hidden=[]", 4),
            (pixels, "network=nature", 4 * 84 * 84),
            (pixels, "network=cnn2013", 4 * 84 * 84),
            (pixels, "algo=rainbow", 4 * 84 * 84),
        ] {
            let cfg = crate::config::load_or(None, base, &[set.to_string()]).expect("config");
            let net =
                QNetwork::from_config(&cfg, obs_dim, 2, tch::Device::Cpu, &mut InitRng::new(0)).expect("net");
            let built: i64 = net
                .vs
                .trainable_variables()
                .iter()
                .map(|t| t.numel() as i64)
                .sum();
            let (estimate, _) = parameters(&cfg, obs_dim, 2);
            assert!(
                (estimate - built as f64).abs() / (built as f64) < 0.001,
                "{set}: {estimate} vs {built}"
            );
        }
        assert_eq!(human(21.3e9), "21.3 GB");
        assert_eq!(human(512.0), "512 B");
    }
}
