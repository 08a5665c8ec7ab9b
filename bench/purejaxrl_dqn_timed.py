"""Times PureJaxRL's dqn.py (fetched by bench/vs_purejaxrl, imported as it
is) on the config its own main() runs, with the XLA compile apart from the
training: one seed, or N seeds in one vmap as its NUM_SEEDS does.

    python bench/purejaxrl_dqn_timed.py PATH/TO/dqn.py --seed 0 [--seeds N]

Prints one JSON line: compile_s, train_s, the seeds, and the mean of the
last logged training returns per seed (PureJaxRL's LogWrapper's).
"""

import argparse
import importlib.util
import json
import time

import jax
import jax.numpy as jnp

# Renamed since PureJaxRL's dqn.py was written; its module reads the old name.
if not hasattr(jax, "tree_map"):
    jax.tree_map = jax.tree.map

# The config PureJaxRL's main() runs (purejaxrl/dqn.py).
CONFIG = {
    "NUM_ENVS": 10,
    "BUFFER_SIZE": 10000,
    "BUFFER_BATCH_SIZE": 128,
    "TOTAL_TIMESTEPS": 5e5,
    "EPSILON_START": 1.0,
    "EPSILON_FINISH": 0.05,
    "EPSILON_ANNEAL_TIME": 25e4,
    "TARGET_UPDATE_INTERVAL": 500,
    "LR": 2.5e-4,
    "LEARNING_STARTS": 10000,
    "TRAINING_INTERVAL": 10,
    "LR_LINEAR_DECAY": False,
    "GAMMA": 0.99,
    "TAU": 1.0,
    "ENV_NAME": "CartPole-v1",
    "WANDB_MODE": "disabled",
}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("dqn_py")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, default=1)
    args = parser.parse_args()
    spec = importlib.util.spec_from_file_location("purejaxrl_dqn", args.dqn_py)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    rngs = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    train = jax.jit(jax.vmap(module.make_train(dict(CONFIG))))
    start = time.perf_counter()
    compiled = train.lower(rngs).compile()
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(rngs))
    train_s = time.perf_counter() - start
    returns = out["metrics"]["returns"]  # [seeds, vector steps]
    last = jnp.mean(returns[:, -1000:], axis=1)
    print(
        json.dumps(
            {
                "compile_s": round(compile_s, 2),
                "train_s": round(train_s, 2),
                "seed": args.seed,
                "seeds": args.seeds,
                "last_returns": [round(float(x), 1) for x in last],
                "jax": jax.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
