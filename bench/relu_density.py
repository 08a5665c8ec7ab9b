"""How many of a trained MLP's hidden units are nonzero after their ReLU, on
the states its own greedy play visits (CartPole-v1, ε = 0.05): the share a
product that skipped zero inputs would keep, for the arithmetic in
docs/speed.md.

    trainer train --config bench/cleanrl_cartpole_dqn.toml --run-dir RUN
    trainer export --run RUN --checkpoint latest --out EXPORT
    "$TRAINER_VENV/bin/python" bench/relu_density.py EXPORT [--episodes 20]

Prints, per hidden layer, the share of nonzero activations and the units
never active on those states.
"""

import argparse
import sys

import gymnasium as gym
import numpy as np
import torch


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("export")
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    sys.path.insert(0, args.export)
    import trainer_qnet

    net = trainer_qnet.load(args.export)
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(0)
    states = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=1000 + episode)
        done = False
        while not done:
            states.append(obs)
            with torch.no_grad():
                action = int(net(torch.tensor(obs).unsqueeze(0)).argmax())
            if rng.random() < 0.05:
                action = int(rng.integers(2))
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    layers = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
    h = torch.tensor(np.array(states))
    with torch.no_grad():
        for i, layer in enumerate(layers[:-1]):
            h = torch.relu(layer(h))
            active = (h > 0).float()
            dead = int((active.mean(0) == 0).sum())
            print(f"hidden layer {i} ({h.shape[1]} units): {active.mean():.3f} nonzero, {dead} units never active")
    print(f"{len(states)} states")


if __name__ == "__main__":
    main()
