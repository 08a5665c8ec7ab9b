# The Python side of trainer's Gymnasium bridge (src/env/gym.rs runs it with
# `python -c`). It makes one Gymnasium env and steps it for the Rust side over
# stdin/stdout in fixed-size binary messages, so a step costs two small pipe
# writes and no JSON.
#
# Start: header  b"TRB1" u32 n, then n bytes of JSON describing the env (once),
#        or      b"TRBE" u32 n, then n bytes of UTF-8 saying why it could not.
# Requests (9 bytes): op u8, arg u64 little-endian.
#   b"R" reset(seed=arg)   b"r" reset()   b"S" step(arg)   b"Q" quit
#   b"G" the unwrapped env's `state` (classic control keeps its f64 state there)
# Replies: status u8 (0 ok, 1 error: then u32 n and n bytes of message), then
#   reset: the observation; step: f64 reward, u8 terminated, u8 truncated,
#   the observation; state: u32 n, then n f64 (n = 0 when the env has none).
#   Observations are the raw bytes of a C-ordered array of
#   the header's shape, as f32 or u8.
# A vector child (a second argument, n) runs n copies as one Gymnasium
# SyncVectorEnv that resets a copy in the step its episode ends (SAME_STEP):
#   b"R" reset(seed=arg), copy i seeded arg + i: status, then n observations;
#   b"V" u64 n, then n u32 actions: status, then n f64 rewards, n u8
#   terminated flags, n u8 truncated flags, n observations (the final one
#   where an episode ended), then the first observation of each copy that
#   was reset, in copy order; b"Q" quit.
import json
import os
import select
import struct
import sys
import time

# A request usually follows a reply within tens of microseconds, sooner than
# the scheduler wakes a sleeping reader: read() first spins this long on a
# non-blocking pipe, then sleeps in select().
SPIN_S = 200e-6


def reader(fd):
    os.set_blocking(fd, False)
    pending = bytearray()

    def read(n):
        deadline = time.perf_counter() + SPIN_S
        while len(pending) < n:
            try:
                chunk = os.read(fd, 65536)
                if not chunk:
                    return b""
                pending.extend(chunk)
                continue
            except BlockingIOError:
                pass
            if time.perf_counter() > deadline:
                select.select([fd], [], [])
        out = bytes(pending[:n])
        del pending[:n]
        return out

    return read


def main():
    # Nothing but our messages may reach stdout: the protocol gets its own
    # copy of fd 1, and fd 1 itself (print(), and C code's printf in an env)
    # goes to stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    read = reader(sys.stdin.fileno())

    def fail_start(message):
        data = message.encode()
        out.write(b"TRBE" + struct.pack("<I", len(data)) + data)
        out.flush()
        sys.exit(1)

    env_id = sys.argv[1]
    try:
        import numpy as np
        import gymnasium as gym
    except Exception as e:  # noqa: BLE001
        fail_start(f"cannot import gymnasium ({e}); install it with scripts/python-extras")
    if env_id.startswith("MinAtar/"):
        try:
            import minatar.gym

            minatar.gym.register_envs()
        except Exception as e:  # noqa: BLE001
            fail_start(f"cannot import minatar ({e}); install it with scripts/python-extras minatar")
    if env_id.startswith("ALE/"):
        try:
            import ale_py

            gym.register_envs(ale_py)
        except Exception as e:  # noqa: BLE001
            fail_start(f"cannot import ale_py ({e}); install it with scripts/python-extras atari")
    num_envs = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    try:
        if num_envs:
            env = gym.vector.SyncVectorEnv(
                [lambda: gym.make(env_id) for _ in range(num_envs)],
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
            )
            obs_space, act_space = env.single_observation_space, env.single_action_space
            spec = env.envs[0].spec
        else:
            env = gym.make(env_id)
            obs_space, act_space = env.observation_space, env.action_space
            spec = env.spec
    except Exception as e:  # noqa: BLE001
        fail_start(f"gymnasium.make failed: {type(e).__name__}: {e}".splitlines()[0])
    if not isinstance(act_space, gym.spaces.Discrete):
        fail_start(f"action space {act_space} is not Discrete; trainer learns discrete actions")
    if not isinstance(obs_space, gym.spaces.Box):
        fail_start(f"observation space {obs_space} is not a Box; trainer takes Box observations")
    image = obs_space.dtype == np.uint8 and len(obs_space.shape) in (2, 3)
    # Boolean [height, width, channels] boxes (MinAtar's) go as channel-major planes of 0/1 bytes.
    planes = obs_space.dtype == np.bool_ and len(obs_space.shape) == 3
    if not image and not planes and len(obs_space.shape) != 1:
        fail_start(
            f"observation shape {obs_space.shape} of {obs_space.dtype} is neither a vector, a uint8 image nor boolean planes"
        )
    dtype = np.uint8 if image or planes else np.float32
    shape = [int(d) for d in obs_space.shape]
    header = {
        "id": env_id,
        "n_actions": int(act_space.n),
        "action_start": int(act_space.start),
        "obs_shape": [shape[2], shape[0], shape[1]] if planes else shape,
        "obs_dtype": "u8" if image else "bool" if planes else "f32",
        # JSON has no infinity: unbounded dimensions as ±f32::MAX.
        "low": [] if image or planes else [max(float(v), -3.4e38) for v in obs_space.low.ravel()],
        "high": [] if image or planes else [min(float(v), 3.4e38) for v in obs_space.high.ravel()],
        "reward_threshold": None if spec is None else spec.reward_threshold,
        "max_episode_steps": None if spec is None else spec.max_episode_steps,
        "num_envs": max(num_envs, 1),
    }
    data = json.dumps(header).encode()
    out.write(b"TRB1" + struct.pack("<I", len(data)) + data)
    out.flush()

    obs_len = 1
    for d in obs_space.shape:
        obs_len *= int(d)
    request = struct.Struct("<cQ")
    start = act_space.start
    def wire(obs):
        """An observation (or a vector env's batch of them) as sent: planes channel-major."""
        if planes:
            obs = np.moveaxis(np.asarray(obs), -1, -3)
        return np.ascontiguousarray(obs, dtype=dtype)

    if num_envs:
        serve_vector(env, num_envs, read, out, request, wire, obs_len, start)
        return
    step_head = struct.Struct("<BdBB")
    while True:
        msg = read(9)
        if len(msg) < 9:
            return
        op, arg = request.unpack(msg)
        try:
            if op == b"S":
                obs, reward, terminated, truncated, _ = env.step(int(arg) + start)
                body = step_head.pack(0, float(reward), bool(terminated), bool(truncated))
            elif op == b"R" or op == b"r":
                obs, _ = env.reset(seed=int(arg)) if op == b"R" else env.reset()
                body = b"\x00"
            elif op == b"G":
                state = getattr(env.unwrapped, "state", None)
                values = [] if state is None else [float(v) for v in np.ravel(state)]
                out.write(b"\x00" + struct.pack(f"<I{len(values)}d", len(values), *values))
                out.flush()
                continue
            elif op == b"Q":
                env.close()
                return
            else:
                raise ValueError(f"unknown request {op!r}")
            arr = wire(obs)
            if arr.size != obs_len:
                raise ValueError(f"the env returned an observation of {arr.size} values; its space has {obs_len}")
            out.write(body + arr.tobytes())
        except Exception as e:  # noqa: BLE001
            message = f"{type(e).__name__}: {e}".splitlines()[0].encode()
            out.write(b"\x01" + struct.pack("<I", len(message)) + message)
        out.flush()


def serve_vector(env, n, read, out, request, wire, obs_len, start):
    import numpy as np

    def rows(obs):
        arr = wire(obs)
        if arr.size != n * obs_len:
            raise ValueError(f"the env returned {arr.size} values for {n} observations of {obs_len}")
        return arr.tobytes()

    def rows_of(obs, ended):
        return wire(np.asarray(obs)[ended]).tobytes()

    while True:
        msg = read(9)
        if len(msg) < 9:
            return
        op, arg = request.unpack(msg)
        actions = b""
        if op == b"V":
            actions = read(4 * n)
            if len(actions) < 4 * n:
                return
        try:
            if op == b"V":
                if arg != n:
                    raise ValueError(f"a vector step of {arg} actions for {n} envs")
                act = np.frombuffer(actions, dtype="<u4").astype(np.int64) + start
                obs, rewards, terminated, truncated, infos = env.step(act)
                ended = np.logical_or(terminated, truncated)
                flags = (
                    np.asarray(rewards, dtype="<f8").tobytes()
                    + np.asarray(terminated, dtype=np.uint8).tobytes()
                    + np.asarray(truncated, dtype=np.uint8).tobytes()
                )
                if ended.any():
                    final = np.array(obs, copy=True)
                    for i in np.flatnonzero(ended):
                        final[i] = infos["final_obs"][i]
                    body = b"\x00" + flags + rows(final) + rows_of(obs, ended)
                else:
                    body = b"\x00" + flags + rows(obs)
            elif op == b"R":
                obs, _ = env.reset(seed=int(arg))
                body = b"\x00" + rows(obs)
            elif op == b"Q":
                env.close()
                return
            else:
                raise ValueError(f"unknown request {op!r} for a vector of envs")
            out.write(body)
        except Exception as e:  # noqa: BLE001
            message = f"{type(e).__name__}: {e}".splitlines()[0].encode()
            out.write(b"\x01" + struct.pack("<I", len(message)) + message)
        out.flush()


main()
