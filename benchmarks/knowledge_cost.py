"""Cost of the knowledge machinery per batch, on real MiniGrid-DoorKey-8x8 observations.

- each MiniGrid rule (``get_key``, ``open_door``, ``go_to_goal``, called as the policy calls them,
  output validation included) and the three together;
- the attention and the mixture (query / inner-key heads, scores, softmax, mixture categorical) with
  the knowledge outputs given, and ``KGRLHead.distribution`` as a whole (rules included);
- how ``KGRLHead.distribution`` grows with the number of knowledge (copies of the rules under new names);
- the forward pass at one batch size: ``KGRLActorCriticPolicy.forward`` vs SB3's
  ``ActorCriticPolicy.forward`` with the same network, as built by ``kgrl train``.

Timings are interleaved over the variants and repeated; medians are reported, in microseconds per call.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import torch as th

from benchmarks.common import (
    DOORKEY_8,
    add_output_arguments,
    build,
    collect_observations,
    median,
    print_table,
    set_threads,
    write_result,
)
from kgrl.knowledge.base import Knowledge
from kgrl.knowledge.minigrid import get_key, go_to_goal, open_door
from kgrl.nn.distributions import KGRLCategoricalDistribution
from kgrl.policies.core import DiscreteKGRLHead

RULES = (get_key, open_door, go_to_goal)


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    add_output_arguments(p)
    p.add_argument("--batches", type=int, nargs="+", default=[16, 256, 4096], help="batch sizes")
    p.add_argument("--n-knowledge", type=int, nargs="+", default=[1, 3, 10, 30], help="knowledge counts")
    p.add_argument("--forward-batch", type=int, default=256, help="batch of the forward-pass comparison")
    p.add_argument("--repeats", type=int, default=7, help="interleaved repeats; medians are reported")
    p.add_argument("--min-time", type=float, default=0.05, help="seconds per variant per repeat")


def time_interleaved(fns: dict[str, Callable[[], Any]], repeats: int, min_time: float) -> dict[str, float]:
    """Median microseconds per call of each function, measured in turns (A B C A B C ...)."""
    iters = {}
    for name, fn in fns.items():  # warm up and size each variant's loop to about min_time
        fn()
        start, n = time.perf_counter(), 0
        while time.perf_counter() - start < min_time / 4:
            fn()
            n += 1
        iters[name] = max(4 * n, 3)
    samples: dict[str, list[float]] = {name: [] for name in fns}
    with th.no_grad():
        for r in range(repeats):
            names = list(fns) if r % 2 == 0 else list(fns)[::-1]
            for name in names:
                fn, n = fns[name], iters[name]
                start = time.perf_counter()
                for _ in range(n):
                    fn()
                samples[name].append((time.perf_counter() - start) / n * 1e6)
    return {name: median(s) for name, s in samples.items()}


def copies(n: int) -> list[Knowledge]:
    """``n`` knowledge: the three MiniGrid rules cycled, under distinct names."""
    return [
        Knowledge(f"{RULES[i % 3].name}_{i}", RULES[i % 3].fn, kind="mask", n_actions=7, description="copy")
        for i in range(n)
    ]


def make_head(knowledge: list[Knowledge], latent_dim: int = 64) -> DiscreteKGRLHead:
    """A KGRL head as the MiniGrid preset builds it (d_k 8, query and key on the 64-unit actor layer)."""
    return DiscreteKGRLHead(knowledge, gym.spaces.Discrete(7), latent_dim=latent_dim, features_dim=64, d_k=8)


def batch_variants(head: DiscreteKGRLHead, obs: th.Tensor) -> dict[str, Callable[[], Any]]:
    """The functions timed at one batch size: each rule, the three, attention+mixture, the whole head."""
    b = obs.shape[0]
    latent, inner = th.randn(b, 64), th.randn(b, 7)
    with th.no_grad():
        klp = head.discrete_probs(obs, head.attention(latent)[1])  # knowledge outputs, given
    dist = KGRLCategoricalDistribution(7)
    fns: dict[str, Callable[[], Any]] = {k.name: (lambda k=k: k(obs, 7)) for k in RULES}
    fns["3 rules"] = lambda: [k(obs, 7) for k in RULES]
    fns["attention+mixture"] = lambda: dist.proba_distribution(inner, head.attention(latent)[0], klp)
    fns["KGRLHead.distribution"] = lambda: head.distribution(obs, latent, inner)
    return fns


def rules_and_head(obs_by_batch: dict[int, th.Tensor], args: argparse.Namespace) -> tuple[list, list]:
    """Rows of the per-batch table and of the knowledge-count table."""
    head = make_head(list(RULES))
    rows = []
    for b, obs in obs_by_batch.items():
        t = time_interleaved(batch_variants(head, obs), args.repeats, args.min_time)
        rows.extend([b, name, us, us / b * 1e3] for name, us in t.items())
    obs = obs_by_batch.get(args.forward_batch, next(iter(obs_by_batch.values())))
    latent, inner = th.randn(obs.shape[0], 64), th.randn(obs.shape[0], 7)
    heads = {n: make_head(copies(n)) for n in args.n_knowledge}
    fns = {f"{n}": (lambda h=h: h.distribution(obs, latent, inner)) for n, h in heads.items()}
    t = time_interleaved(fns, args.repeats, args.min_time)
    base = t[str(args.n_knowledge[0])]
    scaling = [[int(n), obs.shape[0], us, us / base] for n, us in t.items()]
    return rows, scaling


def forward_overhead(obs: th.Tensor, args: argparse.Namespace) -> dict[str, float]:
    """Median microseconds of one forward pass: plain SB3 policy, KGRL with 3 rules, KGRL with none."""
    ppo = build(DOORKEY_8, "rl").policy
    kgrl = build(DOORKEY_8, "kgrl").policy
    empty = build(DOORKEY_8, "kgrl").policy
    empty.kgrl.set_knowledge([], warn_new=False)
    rules = list(RULES)
    return time_interleaved(
        {
            "ActorCriticPolicy.forward": lambda: ppo(obs),
            "KGRLActorCriticPolicy.forward (3 rules)": lambda: kgrl(obs),
            "KGRLActorCriticPolicy.forward (no knowledge)": lambda: empty(obs),
            "3 rules alone": lambda: [k(obs, 7) for k in rules],
        },
        args.repeats,
        args.min_time,
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    set_threads(args.threads)
    sizes = sorted({*args.batches, args.forward_batch})
    pool = collect_observations(DOORKEY_8, max(sizes))
    obs_by_batch = {b: pool[:b].clone() for b in sizes}
    rows, scaling = rules_and_head({b: obs_by_batch[b] for b in args.batches}, args)
    print_table(
        f"Knowledge cost per call on real DoorKey-8x8 observations (torch threads {args.threads or 'default'})",
        ["batch", "what", "us/call", "ns/sample"],
        rows,
    )
    print_table(
        f"KGRLHead.distribution vs number of knowledge (batch {args.forward_batch})",
        ["knowledge", "batch", "us/call", "x (vs first)"],
        scaling,
    )
    fwd = forward_overhead(obs_by_batch[args.forward_batch], args)
    p, k, e = (
        fwd["ActorCriticPolicy.forward"],
        fwd["KGRLActorCriticPolicy.forward (3 rules)"],
        fwd["KGRLActorCriticPolicy.forward (no knowledge)"],
    )
    overhead = {
        "kgrl_forward_over_ppo_forward": k / p,
        "attention_mixture_only_over_ppo": e / p,
        "extra_us_total": k - p,
        "extra_us_attention_mixture": e - p,
        "extra_us_rules": k - e,
    }
    print_table(
        f"Forward pass at batch {args.forward_batch} (no grad, uint8 observations as in rollouts)",
        ["what", "us/call"],
        [[n, v] for n, v in fwd.items()],
    )
    print_table("Forward-pass overhead", ["ratio / extra", "value"], [[n, v] for n, v in overhead.items()])
    settings = {k_: v for k_, v in vars(args).items() if k_ not in ("func", "action", "results_dir")}
    data = {
        "settings": settings,
        "per_batch": [dict(zip(("batch", "what", "us_per_call", "ns_per_sample"), r)) for r in rows],
        "n_knowledge": [dict(zip(("n_knowledge", "batch", "us_per_call", "x_vs_first"), r)) for r in scaling],
        "forward_us": fwd,
        "forward_overhead": overhead,
    }
    path = write_result("knowledge", data, args.results_dir)
    print(f"\nwrote {path}")
    return data
