"""A group's seeds as Ray tasks, for `trainer train --ray ADDRESS`.

src/group/ray.rs runs this file with `python -c` in the project's venv and
one argument, a JSON object:

    {"address": "local" | any address ray.init takes ("auto", "ray://head:10001"),
     "local_cpus": cores for a local instance,
     "cpus": cores each task asks for (the run's torch_threads),
     "tasks": [{"seed": 3, "argv": ["/path/trainer", "train", "--resume", "GROUP/seed folder", "--quiet"]}]}

Each task runs its argv, the binary the group was started with (the same
path on every node, as is the group folder: shared storage), and returns
its exit code and the last line it wrote on stderr. A task's trainer gets
SIGTERM when the Ray worker running it goes (cancelled, shut down, node
lost), so it saves its state as a Ctrl-C would. Progress goes to stderr;
the last line on stdout is a JSON list of {"seed", "code", "error"}, one
per task that returned (none for a task cancelled by an interrupt).
"""

import json
import signal
import sys


def run_seed(argv):
    """One seed's `trainer train`; its exit code and last stderr line."""
    import ctypes
    import subprocess

    def end_with_parent():
        # PR_SET_PDEATHSIG: SIGTERM to the trainer when this worker goes.
        ctypes.CDLL(None).prctl(1, signal.SIGTERM)

    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, preexec_fn=end_with_parent)
    try:
        _, err = proc.communicate()
    except KeyboardInterrupt:
        # ray.cancel: the trainer saves its state, then the task ends.
        proc.terminate()
        _, err = proc.communicate()
    lines = [line for line in err.splitlines() if line.strip()]
    return proc.returncode, lines[-1] if lines else ""


def interrupted(*_):
    # The first Ctrl-C or SIGTERM cancels the tasks; later ones wait for that.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def main():
    spec = json.loads(sys.argv[1])
    try:
        import ray
    except ImportError as e:
        sys.exit(f"error: --ray: cannot import ray ({e}); install it with scripts/python-extras ray")
    options = dict(include_dashboard=False, log_to_driver=False, logging_level="error")
    if spec["address"] == "local":
        ray.init(num_cpus=spec["local_cpus"], **options)
    else:
        ray.init(address=spec["address"], **options)
    # After ray.init, which installs handlers of its own.
    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)
    task = ray.remote(num_cpus=spec["cpus"], max_retries=0)(run_seed)
    pending = {task.remote(t["argv"]): t["seed"] for t in spec["tasks"]}
    total, results = len(pending), []
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            seed = pending.pop(ref)
            try:
                code, error = ray.get(ref)
            except Exception as e:  # the worker died, the node went: the task failed
                code, error = -1, f"the Ray task failed: {str(e).strip().splitlines()[-1]}"
            results.append(dict(seed=seed, code=code, error=error))
            what = {0: "finished", 130: "interrupted", 143: "interrupted"}.get(code, "failed")
            print(f"seed {seed}: {what} ({len(results)} of {total})", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)
    print(json.dumps(results), flush=True)
    ray.shutdown()


if __name__ == "__main__":
    main()
