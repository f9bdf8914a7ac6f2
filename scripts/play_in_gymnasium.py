#!/usr/bin/env python3
"""Plays an agent exported by `pixel-perfect export` in Gymnasium's ALE/Pong-v5 (ale-py), with
PyTorch and the same preprocessing, and prints its win rate and mean score over N games.

    pip install torch safetensors numpy gymnasium ale-py
    python scripts/play_in_gymnasium.py --model results/agents/ppo --games 100

The rules are the agent's (config.json): frameskip, sticky-action probability (ALE's own
repeat_action_probability) and no-op starts (1 to noop_max NOOP frames after each reset). Actions
are sampled from the policy, as `pixel-perfect eval` samples them.
"""

import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pixel_perfect_policy import Observer, load_config  # noqa: E402


def student_t_975(df):
    """Student's t 97.5% quantile (Cornish-Fisher expansion about the normal's; within 1e-3
    of the exact value for df >= 10, within 1% for df >= 3)."""
    z = 1.959963984540054
    return (z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3))


def wilson(wins, n, z=1.959963984540054):
    p = wins / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="an exported folder")
    parser.add_argument("--games", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import gymnasium as gym
    import ale_py
    import torch
    from pixel_perfect_policy import PongPolicy

    gym.register_envs(ale_py)
    config = load_config(args.model)
    policy = PongPolicy.from_folder(args.model)
    rules = config["rules"]
    env = gym.make(
        "ALE/Pong-v5",
        frameskip=rules["frameskip"],
        repeat_action_probability=rules["sticky_action_probability"],
        full_action_space=False,
    )
    ale = env.unwrapped.ale
    minimal = [int(getattr(a, "value", a)) for a in ale.getMinimalActionSet()]
    # Output i of the network is ALE action ale_actions[i]; Gymnasium's actions index the
    # minimal set.
    to_env = [minimal.index(a) for a in config["ale_actions"]]
    rng = np.random.default_rng(args.seed)
    torch.manual_seed(args.seed)

    scores, wins = [], 0
    for game in range(args.games):
        obs, _ = env.reset(seed=args.seed + game)
        noops = int(rng.integers(1, rules["noop_max"] + 1)) if rules["noop_max"] > 0 else 0
        for _ in range(noops):
            ale.act(0)
        if noops:
            obs = ale.getScreenRGB()
        observer = Observer(config)
        x = observer.reset(obs)
        points_for = points_against = 0
        while True:
            p = policy.probabilities(x)
            action = int(rng.choice(len(p), p=p / p.sum()))
            obs, reward, terminated, truncated, _ = env.step(to_env[action])
            if reward > 0:
                points_for += int(reward)
            elif reward < 0:
                points_against += int(-reward)
            if terminated or truncated:
                break
            x = observer.step(obs, action)
        scores.append(points_for - points_against)
        wins += points_for >= 21
        print(f"game {game + 1}: {points_for}-{points_against}", file=sys.stderr)

    n = len(scores)
    mean = float(np.mean(scores))
    sd = float(np.std(scores, ddof=1)) if n > 1 else 0.0
    half = student_t_975(n - 1) * sd / math.sqrt(n) if n > 1 else 0.0
    low, high = wilson(wins, n)
    print(f"model       {args.model}")
    print(f"rules       frameskip {rules['frameskip']}, sticky actions "
          f"{rules['sticky_action_probability']}, no-op starts up to {rules['noop_max']}")
    print(f"games       {n}")
    print(f"win rate    {100 * wins / n:.1f}% (95% CI {100 * low:.1f}%-{100 * high:.1f}%)")
    print(f"mean score  {mean:+.2f} (95% CI {mean - half:+.2f} to {mean + half:+.2f})")


if __name__ == "__main__":
    main()
