"""Helpers shared by the benchmarks: their common options, JSON output, tables, model building.

What runs them (the listing, ``run`` / ``report``, cells, the command recorded) is :mod:`benchmarks.harness`."""

from __future__ import annotations

import argparse
import datetime as _dt
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from benchmarks.harness import RESULTS_DIR, command, write_json
from kgrl.machine import machine_info

DOORKEY_8 = "MiniGrid-DoorKey-8x8-v0"


def add_output_arguments(p: argparse.ArgumentParser, threads: int = 1) -> None:
    """``--threads`` and ``--results-dir``, the options of the benchmarks that write :func:`write_result`."""
    p.add_argument(
        "--threads",
        type=int,
        default=threads,
        help=f"torch intra-op threads (default {threads}: the models are tiny and every op of a small batch pays "
        "for thread hand-offs; 0 keeps torch's default)",
    )
    p.add_argument("--results-dir", default=str(RESULTS_DIR), help="where the JSON results go (default %(default)s)")


def write_result(name: str, data: dict[str, Any], out_dir: Path | str = RESULTS_DIR) -> Path:
    """Write ``data`` (with the command and the machine) to ``out_dir/<name>-<timestamp>.json``; return the path."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = Path(out_dir) / f"{name}-{stamp}.json"
    return write_json(path, {"benchmark": name, "command": command(), "machine": machine_info(), **data})


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a plain-text table with right-aligned columns."""
    cells = [[str(h) for h in header]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    print(f"\n{title}")
    for i, r in enumerate(cells):
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
        if i == 0:
            print("  ".join("-" * w for w in widths))


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"
    return str(x)


def set_threads(n: int | None) -> None:
    """Set torch's intra-op thread count (None: leave torch's default)."""
    if n:
        th.set_num_threads(n)


def build(
    env_id: str,
    method: str,
    n_envs: int | None = 16,
    seed: int = 0,
    algo: str = "ppo",
    knowledge: list[str] | None = None,
    **overrides: Any,
) -> Any:
    """An SB3 model exactly as ``kgrl train`` builds it: preset config, kgrl's env factory, build_model.

    :param n_envs: None: the preset's.
    :param knowledge: the knowledge set (None: the preset's), e.g. an exported agent's ``.kgrl`` file.
    :param overrides: more RunConfig settings (``vec_env``, ``compile``, ``policy_kwargs``, ...).
    """
    from kgrl.envs import make_env
    from kgrl.experiments.build import build_model, env_spec
    from kgrl.experiments.config import resolve_config

    overrides = {"method": method, "seed": seed, "n_envs": n_envs, "device": "cpu", "knowledge": knowledge, **overrides}
    cfg = resolve_config(env_id, algo, overrides=overrides)  # None: the preset's
    env = make_env(env_spec(cfg), n_envs=cfg.envs.n_envs, seed=cfg.seed, vec_env=cfg.envs.vec_env)
    return build_model(cfg, env)


def collect_observations(env_id: str, n: int, seed: int = 0, n_envs: int = 16) -> th.Tensor:
    """``n`` real observations (as the policy receives them) from random play in kgrl's vec env."""
    from kgrl.envs import make_env

    env = make_env(env_id, n_envs=n_envs, seed=seed)
    rng = np.random.default_rng(seed)
    obs = env.reset()
    chunks = []
    total = 0
    while total < n:
        chunks.append(obs.copy())
        total += len(obs)
        obs, *_ = env.step(rng.integers(0, env.action_space.n, size=n_envs))
    env.close()
    return th.as_tensor(np.concatenate(chunks)[:n])
