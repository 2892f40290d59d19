"""Training throughput: PPO-KGRL vs plain PPO vs the raw environment (the ceiling).

Both models are built exactly as ``kgrl train`` builds them (``resolve_config`` with the ppo preset,
``method`` kgrl or rl, then ``build_model``): MiniGridCNN, net_arch pi [64] / vf [64], tanh, the same
PPO hyperparameters, a DummyVecEnv of 16 envs; PPO-KGRL attends over get_key, open_door, go_to_goal.
The raw-env rate steps the same kind of vec env with random actions and no model at all. "PPO-KGRL, SB3's
PPO" is the same KGRL policy on SB3's own PPO class, which calls the knowledge again in every epoch;
``kgrl train`` uses :class:`kgrl.algos.KGRLPPO`, which computes it once per collected state (issue 12).
Variants are interleaved (raw, PPO, PPO-KGRL, raw, ...) and medians reported, because a shared
machine's load drifts.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from benchmarks.common import DOORKEY_8, build, median, print_table, set_threads, write_result


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env", default=DOORKEY_8, help="MiniGrid env id")
    p.add_argument("--frames", type=int, default=32_768, help="training frames per repeat (multiple of 2048)")
    p.add_argument("--repeats", type=int, default=3, help="interleaved repeats; medians are reported")
    p.add_argument("--n-envs", type=int, default=16, help="envs in the DummyVecEnv")
    p.add_argument(
        "--knowledge",
        nargs="+",
        default=None,
        help="PPO-KGRL's knowledge (default: the preset's three rules), e.g. an exported agent's .kgrl file",
    )


def raw_env_fps(env_id: str, frames: int, n_envs: int, seed: int = 0) -> float:
    """Frames/s of random actions through kgrl's vec env (Monitor, DummyVecEnv), no model."""
    from kgrl.envs import make_env

    env = make_env(env_id, n_envs=n_envs, seed=seed)
    rng = np.random.default_rng(seed)
    env.reset()
    steps = max(frames // n_envs, 1)
    actions = rng.integers(0, env.action_space.n, size=(steps, n_envs))
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    elapsed = time.perf_counter() - start
    env.close()
    return steps * n_envs / elapsed


def train_fps(model: Any, frames: int) -> float:
    """Frames/s of ``model.learn`` over ``frames`` more frames (rollouts and updates)."""
    before = model.num_timesteps
    start = time.perf_counter()
    model.learn(frames, reset_num_timesteps=False)
    return (model.num_timesteps - before) / (time.perf_counter() - start)


def on_sb3_ppo(model: Any) -> Any:
    """The same policy (class, settings and weights) and env on SB3's own ``PPO`` class."""
    from stable_baselines3 import PPO

    kwargs = {k: getattr(model, k) for k in ("n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda", "ent_coef")}
    kwargs.update(vf_coef=model.vf_coef, max_grad_norm=model.max_grad_norm, learning_rate=model.learning_rate)
    kwargs.update(clip_range=model.clip_range, device=model.device)
    other = PPO(type(model.policy), model.env, policy_kwargs=model.policy_kwargs, **kwargs)
    other.policy.load_state_dict(model.policy.state_dict())
    return other


def run(args: argparse.Namespace) -> dict[str, Any]:
    set_threads(args.threads)
    kgrl = {"n_envs": args.n_envs, "knowledge": args.knowledge}
    models = {"ppo": build(args.env, "rl", n_envs=args.n_envs), "kgrl": build(args.env, "kgrl", **kgrl)}
    models["kgrl_sb3"] = on_sb3_ppo(build(args.env, "kgrl", **kgrl))
    for m in models.values():  # warm-up: first rollout, allocator, lazy imports
        m.learn(m.n_steps * m.n_envs, reset_num_timesteps=False)
    fps: dict[str, list[float]] = {"raw": [], "ppo": [], "kgrl": [], "kgrl_sb3": []}
    for r in range(args.repeats):
        order = ["raw", "ppo", "kgrl", "kgrl_sb3"] if r % 2 == 0 else ["kgrl_sb3", "kgrl", "ppo", "raw"]
        for name in order:
            if name == "raw":
                fps["raw"].append(raw_env_fps(args.env, args.frames, args.n_envs, seed=r))
            else:
                fps[name].append(train_fps(models[name], args.frames))
        done = ", ".join(f"{k} {v[-1]:.0f} fps" for k, v in fps.items())
        print(f"repeat {r + 1}/{args.repeats}: {done}", flush=True)
    med = {k: median(v) for k, v in fps.items()}
    ratios = {
        "kgrl_over_ppo": med["kgrl"] / med["ppo"],
        "ppo_over_raw_env": med["ppo"] / med["raw"],
        "kgrl_over_raw_env": med["kgrl"] / med["raw"],
        # ratio of the paired (same repeat) measurements, less sensitive to load drift between repeats
        "kgrl_over_ppo_paired_median": median([k / p for k, p in zip(fps["kgrl"], fps["ppo"])]),
        "kgrl_sb3_over_ppo": med["kgrl_sb3"] / med["ppo"],
        "kgrl_over_kgrl_sb3_paired_median": median([k / p for k, p in zip(fps["kgrl"], fps["kgrl_sb3"])]),
    }
    labels = {
        "raw": "raw env (random actions)",
        "ppo": "PPO (SB3)",
        "kgrl": f"PPO-KGRL ({', '.join(args.knowledge) if args.knowledge else '3 rules'}; KGRLPPO)",
        "kgrl_sb3": "PPO-KGRL on SB3's PPO (knowledge in every epoch)",
    }
    print_table(
        f"Training throughput on {args.env}, {args.n_envs} envs, {args.frames} frames x {args.repeats} "
        f"(torch threads {args.threads or 'default'})",
        ["variant", "median frames/s", "per repeat"],
        [[labels[k], med[k], " ".join(f"{x:.0f}" for x in v)] for k, v in fps.items()],
    )
    print_table("Ratios (of medians)", ["ratio", "value"], [[k, v] for k, v in ratios.items()])
    settings = {k: v for k, v in vars(args).items() if k not in ("func", "command", "results_dir")}
    path = write_result(
        "throughput", {"settings": settings, "fps": fps, "median_fps": med, "ratios": ratios}, args.results_dir
    )
    print(f"\nwrote {path}")
    return {"median_fps": med, "ratios": ratios}
