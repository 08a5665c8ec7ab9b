//! A group's seeds as Ray tasks: `trainer train --seeds 0-99 --ray auto`.
//!
//! The binary stays the unit of work. This process makes the group folder
//! as the threads path does, then hands Ray one task per seed still to
//! train; each task is `trainer train --resume GROUP/<seed folder> --quiet`
//! (the same binary, by the same path, on whichever node runs it), which
//! trains that seed alone exactly as a thread would and writes its
//! ordinary run folder. The driver that talks to Ray is `ray_tasks.py`,
//! run in the project's venv; Ray itself comes from PyPI
//! (`scripts/python-extras ray`). When the tasks are done this process
//! writes the group's report from whatever finished, as the threads path
//! does, and `--resume GROUP --ray ADDRESS` trains the rest.
//!
//! Locks: while the tasks run, this process holds the group's lock shared,
//! as each seed's own process does, so the seeds run side by side and no
//! whole-group command starts beside them; it takes the lock whole again
//! to write the report, which also waits for every seed's process to have
//! saved its state and gone.

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::Deserialize;

use super::{GroupOutcome, Job};
use crate::error::{Error, Result};
use crate::interrupt;
use crate::lock::{FolderLock, Hold};

const TASKS_PY: &str = include_str!("ray_tasks.py");

/// How long the report waits for the seeds' processes to save and go
/// once Ray has given them back (an interrupted one is saving its state).
const SAVE_WAIT: Duration = Duration::from_secs(600);

/// What one seed's task came back with.
#[derive(Debug, Clone, Deserialize)]
pub struct TaskResult {
    pub seed: u64,
    pub code: i32,
    pub error: String,
}

/// The Ray address `--ray` names: `local` (a Ray instance on this machine,
/// started and stopped here) or whatever `ray.init(address=...)` takes.
pub fn check_address(address: &str) -> Result<()> {
    if address.trim().is_empty() || address.contains(char::is_whitespace) {
        return Err(Error::Input(format!(
            "--ray {address:?}: an address is `local` (a Ray instance on this machine), `auto` (the cluster this node belongs to) or ray://HOST:PORT"
        )));
    }
    Ok(())
}

/// Trains `jobs` as Ray tasks at `address`, each asking for `cpus` cores
/// (`local_cpus` for a local instance), holding `lock` (the group's, held
/// whole by the caller) shared meanwhile. Returns what each task returned
/// (nothing for a task an interrupt cancelled) with the group lock held
/// whole again.
pub fn train_all(
    lock: &mut FolderLock,
    jobs: &[Job],
    address: &str,
    (cpus, local_cpus): (usize, usize),
) -> Result<Vec<TaskResult>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let trainer = std::env::current_exe()
        .map_err(|e| Error::Failed(format!("--ray: cannot find this program's own path: {e}")))?;
    let spec = serde_json::json!({
        "address": address,
        // A local instance smaller than one task would never run it.
        "local_cpus": local_cpus.max(cpus),
        "cpus": cpus,
        "tasks": jobs.iter().map(|job| serde_json::json!({
            "seed": job.cfg.common.seed,
            "argv": task_argv(&trainer, &job.run.root),
        })).collect::<Vec<_>>(),
    });
    lock.convert(Hold::Shared)?;
    let returned = drive(&spec.to_string());
    let relocked = wait_whole(lock);
    let results = returned?;
    relocked?;
    Ok(results)
}

/// What the tasks did, as the threads path says it: a task that exited
/// otherwise than finishing (a failure, or a signal from outside this
/// command, after which its seed saved its state) is a seed that did not
/// finish, with its reason.
pub fn outcome(results: &[TaskResult]) -> GroupOutcome {
    let failed = results
        .iter()
        .filter(|r| r.code != 0)
        .map(|r| {
            let why = match r.code {
                130 | 143 => "stopped by a signal; its state is saved".to_string(),
                _ if r.error.is_empty() => format!("its trainer exited with {}", r.code),
                _ => r.error.trim_start_matches("error: ").to_string(),
            };
            (r.seed, why)
        })
        .collect();
    GroupOutcome {
        interrupted: interrupt::requested(),
        failed,
    }
}

/// What a Ray run that broke off did: every seed it left unfinished
/// failed with its error (the report still covers the others).
pub fn failed_all(jobs: &[Job], error: &Error) -> GroupOutcome {
    GroupOutcome {
        interrupted: interrupt::requested(),
        failed: jobs
            .iter()
            .filter(|job| !job.run.eval_json().is_file())
            .map(|job| (job.cfg.common.seed, error.to_string()))
            .collect(),
    }
}

/// One task's command line: the seed's folder resumed by this binary
/// (a folder that never saved a state starts from step 0).
fn task_argv(trainer: &Path, run: &Path) -> Vec<String> {
    let absolute = std::path::absolute(run).unwrap_or_else(|_| run.to_path_buf());
    vec![
        trainer.display().to_string(),
        "train".into(),
        "--resume".into(),
        absolute.display().to_string(),
        "--quiet".into(),
    ]
}

/// Runs `ray_tasks.py` on `spec`; its stderr (progress, Ray's own errors)
/// passes through, its last stdout line is the tasks' results. A signal
/// here goes on to it, so that it cancels the tasks (each seed saves).
fn drive(spec: &str) -> Result<Vec<TaskResult>> {
    let python = crate::env::gym::python();
    let mut child = Command::new(&python)
        .args(["-c", TASKS_PY, spec])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .map_err(|e| {
            Error::Failed(format!(
                "--ray: cannot start {} ({e}); set TRAINER_PYTHON, or make the venv with scripts/python-extras ray",
                python.display()
            ))
        })?;
    let mut stdout = child.stdout.take().map(|out| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let mut out = out;
            let _ = out.read_to_string(&mut text);
            text
        })
    });
    let mut forwarded = false;
    let status = loop {
        if let Some(status) = child
            .try_wait()
            .map_err(|e| Error::Failed(format!("--ray: {e}")))?
        {
            break status;
        }
        if interrupt::requested() && !forwarded {
            // SAFETY: a signal to our own child, which has not been reaped.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            forwarded = true;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let text = stdout.take().and_then(|t| t.join().ok()).unwrap_or_default();
    let last = text
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or_default();
    match serde_json::from_str::<Vec<TaskResult>>(last) {
        Ok(results) => Ok(results),
        Err(_) => Err(Error::Failed(format!(
            "--ray: the Ray driver ({}) ended with {status} before reporting its tasks (its error is above)",
            python.display()
        ))),
    }
}

/// The group's lock held whole again, once every seed's process has let
/// go of its share (each holds it until its state is saved).
fn wait_whole(lock: &mut FolderLock) -> Result<()> {
    let start = Instant::now();
    loop {
        match lock.convert(Hold::Exclusive) {
            Ok(()) => return Ok(()),
            Err(e) if start.elapsed() > SAVE_WAIT => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_with_spaces_or_none_is_refused_in_one_line() {
        assert!(check_address("local").is_ok());
        assert!(check_address("ray://head:10001").is_ok());
        for bad in ["", " ", "ray://a b"] {
            let e = check_address(bad).unwrap_err().to_string();
            assert!(
                e.contains("--ray") && e.contains("local") && !e.contains('\n'),
                "{e}"
            );
        }
    }

    #[test]
    fn a_task_resumes_its_seed_folder_by_its_absolute_path_quietly() {
        let argv = task_argv(Path::new("/opt/trainer"), Path::new("g/seed0"));
        assert_eq!(argv[..3], ["/opt/trainer", "train", "--resume"]);
        assert!(Path::new(&argv[3]).is_absolute() && argv[3].ends_with("g/seed0"));
        assert_eq!(argv[4], "--quiet");
    }
}
