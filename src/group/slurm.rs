//! A group's seeds as a SLURM job array: `trainer train --seeds 0-99
//! --emit slurm` makes the group folder and writes `GROUP/slurm.sh`, one
//! array task per seed, each `trainer train --resume GROUP/<seed folder>`
//! (a folder that never saved a state starts from step 0; a finished one is
//! skipped). The script asks SLURM for SIGTERM two minutes before a task's
//! time runs out (`--signal=B:TERM@120`) and passes it to the trainer, which
//! saves its state and exits 143; the task then requeues itself, and
//! `--requeue` lets SLURM requeue it on preemption, so each seed continues
//! from what it saved until it finishes. The report is one more command
//! after the array (`trainer train --resume GROUP`, which trains nothing
//! when every seed has finished). docs/clusters.md has the commands.

use std::path::Path;

use super::Group;
use crate::error::{Error, Result};

/// `GROUP/slurm.sh`.
pub fn script_path(group: &Group) -> std::path::PathBuf {
    group.root.join("slurm.sh")
}

/// Writes the array script for `group` (trained by `trainer`, `cpus`
/// cores a task) and returns its path.
pub fn write(group: &Group, trainer: &Path, cpus: usize) -> Result<std::path::PathBuf> {
    let root = std::path::absolute(&group.root).map_err(|e| Error::io(&group.root, e))?;
    let dirs: Vec<&str> = group.members.seeds.iter().map(|m| m.dir.as_str()).collect();
    let text = script(&root, &dirs, trainer, cpus);
    let path = script_path(group);
    crate::files::write_whole(&path, text.as_bytes())?;
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
        .map_err(|e| Error::io(&path, e))?;
    Ok(path)
}

/// The job-array script: task i trains the folder `dirs[i]` of the group
/// at `root` with `trainer`.
pub fn script(root: &Path, dirs: &[&str], trainer: &Path, cpus: usize) -> String {
    let name = root
        .file_name()
        .map_or("group".into(), |n| n.to_string_lossy().into_owned());
    let folders: String = dirs.iter().map(|d| format!("    {}\n", quote(d))).collect();
    let last = dirs.len().saturating_sub(1);
    let (root, trainer) = (
        quote(&root.display().to_string()),
        quote(&trainer.display().to_string()),
    );
    format!(
        r#"#!/usr/bin/env bash
# One seed of the group {name} per array task, written by `trainer train --emit slurm`.
#   jid=$(sbatch --parsable slurm.sh)
#   sbatch --dependency=afterany:"$jid" --wrap "{trainer_plain} train --resume {root_plain} --quiet"
# The second job writes the group's report once the array is done.
#SBATCH --job-name=trainer-{name}
#SBATCH --array=0-{last}
#SBATCH --cpus-per-task={cpus}
#SBATCH --signal=B:TERM@120
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
group={root}
trainer={trainer}
folders=(
{folders})
run="$group/${{folders[$SLURM_ARRAY_TASK_ID]}}"
if [ -f "$run/eval.json" ]; then
    echo "$run has finished; nothing to train"
    exit 0
fi
# SIGTERM (SLURM's warning before the time limit, or a preemption) goes on
# to the trainer, which saves its state and exits 143.
"$trainer" train --resume "$run" --quiet &
pid=$!
trap 'kill -TERM "$pid" 2>/dev/null || true' TERM
code=0
while kill -0 "$pid" 2>/dev/null; do
    code=0
    wait "$pid" || code=$?
done
case "$code" in
    0) ;;
    130|143) scontrol requeue "$SLURM_JOB_ID" ;;  # continues from the saved state
    *) exit "$code" ;;
esac
"#,
        trainer_plain = trainer.trim_matches('\''),
        root_plain = root.trim_matches('\''),
    )
}

/// `s` as one shell word.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_array_task_per_seed_folder_each_resuming_its_own() {
        let text = script(
            Path::new("/shared/g"),
            &["a__0", "a__1", "a__2"],
            Path::new("/opt/trainer"),
            2,
        );
        assert!(text.contains("#SBATCH --array=0-2\n"), "{text}");
        assert!(text.contains("#SBATCH --cpus-per-task=2\n"));
        assert!(text.contains("#SBATCH --signal=B:TERM@120\n") && text.contains("#SBATCH --requeue\n"));
        assert!(text.contains("    'a__1'\n"));
        assert!(text.contains(r#""$trainer" train --resume "$run" --quiet &"#));
        assert!(text.contains("group='/shared/g'") && text.contains("trainer='/opt/trainer'"));
    }

    #[test]
    fn a_quote_in_a_path_stays_one_word() {
        assert_eq!(quote("it's"), r"'it'\''s'");
    }
}
