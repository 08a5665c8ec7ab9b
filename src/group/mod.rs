//! Many seeds in one command: `trainer train --seeds 0-9` trains one
//! ordinary run per seed (its own env, replay buffer, ε schedule, random
//! stream and run folder, loadable by `eval` and resumable alone) inside a
//! group folder, `jobs` at a time on threads, and writes the group's report
//! (`report.rs`: IQM and mean with bootstrap intervals, curves).
//!
//! Two ways to train them, both with every seed's own env, replay, ε and
//! random stream:
//! - batched (`batched.rs`): fresh MLP runs that stop only at
//!   `total_timesteps` are split into one chunk per thread; a chunk's seeds
//!   step in lockstep, their weights in one set of `[K, …]` tensors and
//!   their actions chosen by one batched greedy call. Each agent's update
//!   is its own libtorch-free one (`agent::direct`) where that applies, so
//!   a step is its lone run's bit for bit; else the forward and backward
//!   passes of all K run as batched products, equal to the lone run's to
//!   float tolerance. Either way a seed's run equals its lone run's to
//!   float tolerance, not necessarily bit for bit (a batched greedy call
//!   can break a near-tie the other way).
//! - threads: anything else (conv nets, tables, resumes, early stops): each
//!   seed runs exactly the code a single `trainer train --seed S` runs, so
//!   its returns are those of the seed alone, bit for bit (tested).

pub mod batched;
pub mod report;
pub mod stats;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::agent::DqnAgent;
use crate::config::Config;
use crate::error::{Error, Result};
use crate::interrupt;
use crate::metrics::progress::{Progress, Verbosity};
use crate::run_dir::RunDir;
use crate::train::{self, DqnRun, RunStatus};
use batched::BatchedAgents;
use report::{SeedResult, Summary};

/// What `group.json` holds: the seeds and their run folders (relative).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Members {
    pub seeds: Vec<Member>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Member {
    pub seed: u64,
    pub dir: String,
}

/// A group folder: `group.json`, `summary.json`, `summary.md`,
/// `curves.png`, and one run folder per seed.
#[derive(Debug, Clone)]
pub struct Group {
    pub root: PathBuf,
    pub members: Members,
}

impl Group {
    pub fn members_file(root: &Path) -> PathBuf {
        root.join("group.json")
    }

    /// Whether `dir` is a group folder (it has a `group.json`).
    pub fn is_group(dir: &Path) -> bool {
        Self::members_file(dir).is_file()
    }

    /// Creates the group folder (`dir`, or `runs/<env>__<algo>__seeds<first>-<last>__<time>`)
    /// and one run folder per seed, each with its config.
    pub fn create(dir: Option<&Path>, cfg: &Config, seeds: &[u64], force: bool) -> Result<Self> {
        let secs = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let (first, last) = (
            seeds.first().copied().unwrap_or(0),
            seeds.last().copied().unwrap_or(0),
        );
        let root = dir.map(Path::to_path_buf).unwrap_or_else(|| {
            PathBuf::from("runs").join(format!(
                "{}__{}__seeds{first}-{last}__{secs}",
                cfg.common.env.file_name(),
                cfg.common.algo
            ))
        });
        let held = std::fs::read_dir(&root)
            .map(|mut d| d.next().is_some())
            .unwrap_or(false);
        if held && !force {
            return Err(Error::Input(format!(
                "group folder {} already holds files; pass --force to replace the group, or choose another --run-dir",
                root.display()
            )));
        }
        if held && Self::is_group(&root) {
            // --force: the earlier group's report and seed folders go.
            let old = Self::open(&root)?;
            for m in &old.members.seeds {
                let path = root.join(&m.dir);
                std::fs::remove_dir_all(&path).map_err(|e| Error::io(&path, e))?;
            }
            for name in ["group.json", "summary.json", "summary.md", "curves.png"] {
                let _ = std::fs::remove_file(root.join(name));
            }
        }
        std::fs::create_dir_all(&root).map_err(|e| Error::io(&root, e))?;
        let members = Members {
            seeds: seeds
                .iter()
                .map(|&seed| Member {
                    seed,
                    dir: format!(
                        "{}__{}__{seed}__{secs}",
                        cfg.common.env.file_name(),
                        cfg.common.algo
                    ),
                })
                .collect(),
        };
        for m in &members.seeds {
            RunDir::create(Some(&root.join(&m.dir)), &with_seed(cfg, m.seed), force)?;
        }
        let json = serde_json::to_string_pretty(&members).map_err(|e| Error::Input(e.to_string()))?;
        crate::files::write_whole(&Self::members_file(&root), (json + "\n").as_bytes())?;
        Ok(Self { root, members })
    }

    /// An existing group folder.
    pub fn open(root: &Path) -> Result<Self> {
        let path = Self::members_file(root);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let members: Members = serde_json::from_str(&text)
            .map_err(|e| Error::Input(format!("{}: not a group.json: {e}", path.display())))?;
        Ok(Self {
            root: root.to_path_buf(),
            members,
        })
    }

    /// The run folder of each seed.
    pub fn runs(&self) -> Vec<(u64, RunDir)> {
        self.members
            .seeds
            .iter()
            .map(|m| {
                (
                    m.seed,
                    RunDir {
                        root: self.root.join(&m.dir),
                    },
                )
            })
            .collect()
    }
}

/// `cfg` with `seed`.
pub fn with_seed(cfg: &Config, seed: u64) -> Config {
    let mut cfg = cfg.clone();
    cfg.common.seed = seed;
    cfg
}

/// One seed to train: its config and folder, and whether it continues a
/// saved state (else it starts fresh; a finished seed is not listed).
pub struct Job {
    pub cfg: Config,
    pub run: RunDir,
    pub resume: bool,
}

/// What a group's training did.
pub struct GroupOutcome {
    pub interrupted: bool,
    /// Seeds that failed, with their one-line reason.
    pub failed: Vec<(u64, String)>,
}

/// Why `jobs` cannot train batched (None: they can).
pub fn not_batchable(jobs: &[Job]) -> Option<&'static str> {
    let Some(first) = jobs.first().map(|j| &j.cfg) else {
        return Some("no seed left to train");
    };
    let why = if jobs.len() < 2 {
        "one seed"
    } else if first.common.algo.is_tabular() {
        "tables train apart"
    } else if first.dqn.network.is_conv() {
        "conv nets train apart"
    } else if first.rainbow.any() {
        "the DQN extensions (dueling, prioritized replay, n_step, noisy, distributional) train apart"
    } else if jobs.iter().any(|j| j.resume) {
        "resumed runs train apart"
    } else if first.dqn.device.resolve() != Ok(tch::Device::Cpu) {
        "the batched path runs on the CPU"
    } else if first.common.early_stop || first.common.max_episodes > 0 || first.eval.eval_stop_at.is_finite()
    {
        "early_stop, max_episodes and eval_stop_at end seeds at different steps"
    } else {
        let mut rest: Vec<Config> = jobs.iter().map(|j| j.cfg.clone()).collect();
        rest.iter_mut().for_each(|c| c.common.seed = 0);
        if rest.windows(2).any(|w| w[0] != w[1]) {
            "the seeds' configs differ beyond their seed"
        } else {
            return None;
        }
    };
    Some(why)
}

/// Where each seed is, for the progress line: its status and whether it
/// is under way.
type Slots = [Mutex<(RunStatus, bool)>];

fn set(slot: &Mutex<(RunStatus, bool)>, status: RunStatus, running: bool) {
    if let Ok(mut s) = slot.lock() {
        *s = (status, running);
    }
}

/// Trains `jobs` on `threads` threads: batched (see [`not_batchable`]) in
/// `threads` lockstep chunks of seeds, one per thread, or else one seed at
/// a time per thread. Writes each seed's `eval.json` when it finishes; one
/// progress line for all of them.
pub fn train_all(jobs: Vec<Job>, threads: usize, batch: bool, verbosity: Verbosity) -> GroupOutcome {
    if jobs.is_empty() {
        return GroupOutcome {
            interrupted: false,
            failed: Vec::new(),
        };
    }
    let batched = batch && not_batchable(&jobs).is_none();
    let workers = threads.clamp(1, jobs.len().max(1));
    let total: u64 = jobs.iter().map(|j| j.cfg.common.total_timesteps).sum();
    let slots: Vec<Mutex<(RunStatus, bool)>> = jobs.iter().map(|_| Mutex::new(Default::default())).collect();
    let failed = Mutex::new(Vec::new());
    let interrupted = std::sync::atomic::AtomicBool::new(false);
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let workers_done = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for w in 0..workers {
            let (jobs, slots, failed, interrupted, next, finished) =
                (&jobs, &slots, &failed, &interrupted, &next, &finished);
            let workers_done = &workers_done;
            scope.spawn(move || {
                // Counted however the worker ends, a panic included, so the
                // progress loop below always ends.
                let _done = Done(workers_done);
                let (stopped, failures) = if batched {
                    // Chunk w of `workers` nearly equal chunks, in order.
                    let (from, to) = (w * jobs.len() / workers, (w + 1) * jobs.len() / workers);
                    let chunk = &jobs[from..to];
                    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        train_batched(chunk, &slots[from..to])
                    }))
                    .unwrap_or_else(|_| {
                        let panicked = |j: &Job| {
                            (
                                j.cfg.common.seed,
                                "the run panicked (see the line above)".to_string(),
                            )
                        };
                        (false, chunk.iter().map(panicked).collect())
                    });
                    finished.fetch_add(to - from, Ordering::SeqCst);
                    result
                } else {
                    train_one_by_one(jobs, slots, next, finished)
                };
                if stopped {
                    interrupted.store(true, Ordering::SeqCst);
                }
                if let Ok(mut f) = failed.lock() {
                    f.extend(failures);
                }
            });
        }
        let mut progress = Progress::new(verbosity, total, 0);
        while workers_done.load(Ordering::SeqCst) < workers {
            std::thread::sleep(Duration::from_millis(100));
            let snapshot: Vec<(RunStatus, bool)> = slots
                .iter()
                .map(|s| s.lock().map(|s| *s).unwrap_or_default())
                .collect();
            let done: u64 = snapshot.iter().map(|s| s.0.step).sum();
            progress.update(done, || {
                status_line(&jobs, &snapshot, finished.load(Ordering::SeqCst))
            });
        }
        progress.finish();
    });
    GroupOutcome {
        interrupted: interrupted.load(Ordering::SeqCst) || interrupt::requested(),
        failed: failed.into_inner().unwrap_or_default(),
    }
}

/// Adds one to its counter when dropped.
struct Done<'a>(&'a AtomicUsize);

impl Drop for Done<'_> {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }
}

/// Writes a finished seed's `eval.json` (nothing for an interrupted one).
fn record(job: &Job, outcome: train::Outcome) -> Result<bool> {
    if outcome.interrupted {
        return Ok(true);
    }
    outcome.eval_summary(&job.run).write(&job.run.eval_json())?;
    Ok(false)
}

/// Takes the next seed not yet taken until none is left (or a signal
/// came), each trained as `trainer train` alone would. Returns whether a
/// seed was interrupted, and the seeds that failed.
fn train_one_by_one(
    jobs: &[Job],
    slots: &Slots,
    next: &AtomicUsize,
    finished: &AtomicUsize,
) -> (bool, Vec<(u64, String)>) {
    let (mut stopped, mut failed) = (false, Vec::new());
    while !interrupt::requested() {
        let i = next.fetch_add(1, Ordering::SeqCst);
        let Some(job) = jobs.get(i) else { break };
        let mut observe = |s: &RunStatus| set(&slots[i], *s, true);
        // A panic (libtorch failing to allocate) fails this seed, not the group.
        let trained = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            train::train_observed(&job.cfg, &job.run, Verbosity::Quiet, job.resume, &mut observe)
        }))
        .unwrap_or_else(|_| Err(Error::Failed("the run panicked (see the line above)".to_string())));
        match trained.and_then(|outcome| record(job, outcome)) {
            Ok(interrupted) => stopped |= interrupted,
            Err(e) => failed.push((job.cfg.common.seed, e.to_string())),
        }
        if let Ok(mut s) = slots[i].lock() {
            s.1 = false;
        }
        finished.fetch_add(1, Ordering::SeqCst);
    }
    (stopped, failed)
}

/// `jobs` on this thread in lockstep, their networks batched. A seed that
/// fails stops the others, which save their state (a resume continues
/// them on threads); the failed one keeps its last finite checkpoint.
fn train_batched(jobs: &[Job], slots: &Slots) -> (bool, Vec<(u64, String)>) {
    let mut runs = Vec::new();
    for job in jobs {
        match DqnRun::new(&job.cfg, &job.run, Verbosity::Quiet) {
            Ok(run) => runs.push(run),
            Err(e) => return (false, vec![(job.cfg.common.seed, e.to_string())]),
        }
    }
    let group = {
        let mut agents: Vec<&mut DqnAgent> = runs.iter_mut().map(DqnRun::agent_mut).collect();
        BatchedAgents::adopt(&mut agents)
    };
    let (Some(group), Some(first)) = (group, jobs.first()) else {
        let seed = jobs.first().map_or(0, |j| j.cfg.common.seed);
        return (false, vec![(seed, "the networks cannot be batched".to_string())]);
    };
    let cfg = &first.cfg;
    let k = runs.len();
    let mut interrupted = false;
    let mut stepped = || -> std::result::Result<(), (usize, Error)> {
        let at = |i: usize| move |e: Error| (i, e);
        while !runs.iter().all(DqnRun::finished) {
            if interrupt::requested() {
                interrupted = true;
                return Ok(());
            }
            let obs: Vec<f32> = runs
                .iter()
                .flat_map(|r| r.observation().iter().copied())
                .collect();
            let greedy = group.greedy_actions(&obs, k);
            for (i, (run, &action)) in runs.iter_mut().zip(&greedy).enumerate() {
                run.act(|_, _| action).map_err(at(i))?;
            }
            if runs[0].learning_due() {
                for _ in 0..cfg.dqn.gradient_steps {
                    let batches: Vec<_> = runs.iter_mut().map(DqnRun::sample).collect();
                    let stats = {
                        let mut agents: Vec<&mut DqnAgent> = runs.iter_mut().map(DqnRun::agent_mut).collect();
                        group.update(&mut agents, &batches)
                    };
                    for (i, run) in runs.iter_mut().enumerate() {
                        if run.log_due() {
                            run.record_update(&stats.of(i)).map_err(at(i))?;
                        }
                    }
                    if interrupt::requested() {
                        break;
                    }
                }
            }
            if runs[0].sync_due() {
                group.sync_targets(cfg.dqn.tau);
            }
            for (i, run) in runs.iter_mut().enumerate() {
                run.end_step();
                run.evaluate_if_due().map_err(at(i))?;
                run.checkpoint_if_due().map_err(at(i))?;
                set(&slots[i], run.status(), true);
            }
        }
        Ok(())
    };
    let result = stepped();
    let mut failed = Vec::new();
    let broken = match result {
        Ok(()) => None,
        Err((i, e)) => {
            failed.push((jobs[i].cfg.common.seed, e.to_string()));
            Some(i)
        }
    };
    let stop = interrupted || broken.is_some();
    let mut stopped = interrupted;
    for (i, (run, job)) in runs.into_iter().zip(jobs).enumerate() {
        if let Ok(mut s) = slots[i].lock() {
            s.1 = false;
        }
        if Some(i) == broken {
            continue;
        }
        match run.finish(stop).and_then(|outcome| record(job, outcome)) {
            Ok(interrupted) => stopped |= interrupted,
            Err(e) => failed.push((job.cfg.common.seed, e.to_string())),
        }
    }
    (stopped, failed)
}

/// `seeds 3/10 done  s4 mean(40) 212.4  s5 mean(40) 96.0`.
fn status_line(jobs: &[Job], snapshot: &[(RunStatus, bool)], finished: usize) -> String {
    let running: Vec<String> = jobs
        .iter()
        .zip(snapshot)
        .filter(|(_, s)| s.1)
        .map(|(j, s)| {
            format!(
                "s{} mean({}) {:.1}",
                j.cfg.common.seed, j.cfg.common.solved_window, s.0.rolling_mean
            )
        })
        .collect();
    format!("seeds {finished}/{} done  {}", jobs.len(), running.join("  "))
}

/// The group's summary, read from every seed's folder (nothing written).
pub fn summarize(group: &Group, cfg: &Config) -> Result<Summary> {
    let seeds: Vec<SeedResult> = group
        .runs()
        .iter()
        .map(|(seed, run)| SeedResult::read(*seed, run, cfg))
        .collect::<Result<_>>()?;
    Ok(Summary::new(cfg, seeds))
}

/// The config the group's first seed ran with (the group's, but its seed).
pub fn config_of(group: &Group) -> Result<Config> {
    let (_, run) = group
        .runs()
        .into_iter()
        .next()
        .ok_or_else(|| Error::Input(format!("group folder {} lists no seeds", group.root.display())))?;
    Ok(crate::config::load_run(&run.config(), &[])?)
}

/// Reads every seed's folder and writes the group's `summary.json`,
/// `summary.md` and `curves.png`.
pub fn report(group: &Group, cfg: &Config) -> Result<Summary> {
    let summary = summarize(group, cfg)?;
    summary.write(&group.root)?;
    let curve = report::iqm_curve(&summary.seeds);
    let label = format!(
        "{} {} ({} seeds)",
        cfg.common.env,
        cfg.common.algo,
        summary.seeds.len()
    );
    report::write_curves(
        &group.root.join("curves.png"),
        &format!("{label}: IQM of the rolling mean, 95 % band"),
        &[(label.clone(), curve)],
        cfg.common.solved_threshold,
    )?;
    Ok(summary)
}
