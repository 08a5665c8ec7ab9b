//! Many seeds in one command: `trainer train --seeds 0-9` trains one
//! ordinary run per seed (its own env, replay buffer, ε schedule, random
//! stream and run folder, loadable by `eval` and resumable alone) inside a
//! group folder, `jobs` at a time on threads, and writes the group's report
//! (`report.rs`: IQM and mean with bootstrap intervals, curves).
//!
//! Each seed runs on a thread of its own exactly the code a single
//! `trainer train --seed S` runs (the same update path, chosen per agent),
//! so its run folder holds what that seed alone would write: the same
//! bits on one machine (tested in `tests/group.rs`).

pub mod ray;
pub mod report;
pub mod slurm;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::error::{Error, Result};
use crate::interrupt;
use crate::metrics::progress::{Progress, Verbosity};
use crate::run_dir::RunDir;
use crate::train::{self, RunStatus};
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
        let secs = unix_seconds();
        let root = dir.map_or_else(|| Self::default_root(cfg, seeds), Path::to_path_buf);
        let held = std::fs::read_dir(&root)
            .map(|d| {
                d.filter_map(|e| e.ok())
                    .any(|e| e.file_name() != crate::lock::LOCK_FILE)
            })
            .unwrap_or(false);
        if held && !force {
            return Err(Error::Input(format!(
                "group folder {} already holds files; pass --force to replace the group, or choose another --run-dir",
                root.display()
            )));
        }
        if held && Self::is_group(&root) {
            // --force: the earlier group's report and the run files of its
            // seeds go; a seed's folder goes only when nothing else is left in it.
            let old = Self::open(&root)?;
            for (_, run) in old.runs() {
                run.remove_run_files()?;
                let _ = std::fs::remove_dir(&run.root);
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

    /// `runs/<env>__<algo>__seeds<first>-<last>__<unix time>`.
    pub fn default_root(cfg: &Config, seeds: &[u64]) -> PathBuf {
        let (first, last) = (
            seeds.first().copied().unwrap_or(0),
            seeds.last().copied().unwrap_or(0),
        );
        PathBuf::from("runs").join(format!(
            "{}__{}__seeds{first}-{last}__{}",
            cfg.common.env.file_name(),
            cfg.common.algo,
            unix_seconds()
        ))
    }

    /// An existing group folder. Every member must be a folder directly
    /// inside it (one plain name, not a link): `group.json` is read back
    /// from disk, and a path in it never leads outside the group.
    pub fn open(root: &Path) -> Result<Self> {
        let path = Self::members_file(root);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let members: Members = serde_json::from_str(&text)
            .map_err(|e| Error::Input(format!("{}: not a group.json: {e}", path.display())))?;
        for m in &members.seeds {
            let mut parts = Path::new(&m.dir).components();
            let plain = matches!(
                (parts.next(), parts.next()),
                (Some(std::path::Component::Normal(_)), None)
            ) && !m.dir.contains('/');
            if !plain {
                return Err(Error::Input(format!(
                    "{}: seed {}'s folder {:?} is not a plain name inside the group; a member is one folder name, such as cartpole__ddqn__{}__1700000000",
                    path.display(),
                    m.seed,
                    m.dir,
                    m.seed
                )));
            }
            let member = root.join(&m.dir);
            if std::fs::symlink_metadata(&member).is_ok_and(|meta| !meta.is_dir()) {
                return Err(Error::Input(format!(
                    "{}: seed {}'s folder {} is not a folder (a link or a file); a member is a folder inside the group",
                    path.display(),
                    m.seed,
                    member.display()
                )));
            }
        }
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

fn unix_seconds() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// The locks a command writing into the run folder `dir` holds: the
/// folder's own and, when the folder is a member of a group, the group's
/// (shared: the seeds of a group may run as processes of their own at once).
#[derive(Debug)]
pub struct RunLocks {
    _held: Vec<crate::lock::FolderLock>,
}

/// Locks the run folder `dir` and the group folder around it, if any.
pub fn lock_run_folder(dir: &Path) -> Result<RunLocks> {
    let mut held = Vec::new();
    if let Some(parent) = dir.parent().filter(|p| Group::is_group(p)) {
        held.push(crate::lock::FolderLock::acquire_shared(parent)?);
    }
    held.push(crate::lock::FolderLock::acquire(dir)?);
    Ok(RunLocks { _held: held })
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

/// Where each seed is, for the progress line: its status and whether it
/// is under way.
type Slots = [Mutex<(RunStatus, bool)>];

fn set(slot: &Mutex<(RunStatus, bool)>, status: RunStatus, running: bool) {
    if let Ok(mut s) = slot.lock() {
        *s = (status, running);
    }
}

/// Trains `jobs` on `threads` threads, one seed at a time per thread.
/// Writes each seed's `eval.json` when it finishes; one progress line for
/// all of them.
pub fn train_all(jobs: Vec<Job>, threads: usize, verbosity: Verbosity) -> GroupOutcome {
    if jobs.is_empty() {
        return GroupOutcome {
            interrupted: false,
            failed: Vec::new(),
        };
    }
    let workers = threads.clamp(1, jobs.len().max(1));
    let total: u64 = jobs.iter().map(|j| j.cfg.common.total_timesteps).sum();
    let slots: Vec<Mutex<(RunStatus, bool)>> = jobs.iter().map(|_| Mutex::new(Default::default())).collect();
    let failed = Mutex::new(Vec::new());
    let interrupted = std::sync::atomic::AtomicBool::new(false);
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let workers_done = AtomicUsize::new(0);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            let (jobs, slots, failed, interrupted, next, finished) =
                (&jobs, &slots, &failed, &interrupted, &next, &finished);
            let workers_done = &workers_done;
            scope.spawn(move || {
                // Counted however the worker ends, a panic included, so the
                // progress loop below always ends.
                let _done = Done(workers_done);
                let (stopped, failures) = train_one_by_one(jobs, slots, next, finished);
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
