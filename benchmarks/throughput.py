"""Training throughput: PPO-KGRL vs plain PPO vs the raw environment (the ceiling), and SAC-KGRL vs SAC.

Every model is built exactly as ``kgrl train`` builds it (``resolve_config`` with the preset, ``method``
kgrl or rl, then ``build_model``): MiniGridCNN, net_arch pi [64] / vf [64], tanh, the same PPO
hyperparameters, 16 envs; PPO-KGRL attends over get_key, open_door, go_to_goal. The variants:

- ``raw``, ``raw_shm``: the vec env alone, random actions, no model: ``DummyVecEnv`` (every env in this
  process; the ceiling) and kgrl's ``SharedMemoryVecEnv`` (``vec_env: shm``).
- ``ppo``: SB3's ``PPO`` on a ``DummyVecEnv``, as SB3 runs by default ("plain SB3 PPO").
- ``ppo_shm``: the same on the shared-memory vec env: PPO with the env pipeline of ``kgrl``.
- ``kgrl_dummy``: PPO-KGRL (``KGRLPPO``: the knowledge once per collected state, rollouts in inference
  mode) on a ``DummyVecEnv``: PPO-KGRL with the env pipeline of ``ppo``.
- ``kgrl``: PPO-KGRL as ``kgrl train`` runs it by default: ``vec_env: auto``, which is ``shm`` for 16
  envs on 2 cores or more (``dummy`` on one core), and there PPO's update on 2 threads (the env workers idle
  during it).
- ``kgrl_pipelined``: PPO-KGRL on ``vec_env: shm_pipelined``, whose rollouts are double-buffered
  (:mod:`kgrl.algos.pipelined`: the policy acts on one slice of envs while the other steps).
- ``kgrl_threads1``: the default with ``--train-threads 1``: PPO's update on one core, as before it took two.
- ``kgrl_fast``: the default plus ``--compile`` (the rollouts' forward pass through ``torch.compile``,
  compiled before the timing starts), not the default because it rounds differently, and ``--train-threads 2``.
- ``ppo_torchpool`` (``--variants`` only): ``ppo`` with ``torch.nn.MaxPool2d(2)`` in the CNN where kgrl's
  ``MaxPool2x2`` (the same outputs and gradients, on channels-last memory) is: what that change saves.
- ``kgrl_sb3`` (``--variants`` only): the KGRL policy on SB3's own ``PPO``, which calls the knowledge
  again in every epoch.

After the variants, ``phases_ms`` times the default PPO-KGRL's parts: one rollout, one update, and the policy's
forward pass on every env's observations and on half of them. ``targets`` gives kgrl train's default against
:data:`TARGETS` (paired ratios): at least 1.1x SB3 PPO, 0.6 of the raw env, and 2x the authors' KIAN.

With ``--sac``, also SAC-KGRL with inner_sac (the Fetch preset's, handover included) against plain SAC on
FetchReach: steps per second of ``learn`` with updates on (after the preset's warm-up without them), and
the same with ``inner_batch: shared`` (the inner step on SAC's own replay batch: one sample per update),
and the paper's SAC-KGRL (``inner_sac`` off: the mixture's cost alone). The inner step itself is then
timed alone, on the SAC-KGRL model, and ``sac_kgrl_bound`` is what SAC-KGRL with inner_sac would reach
against SAC if everything but that step were free: SAC's step time over SAC's plus the inner step's. The
inner step is one more SAC actor update (a replay sample, the inner actor's forward, the critics' forward,
a backward pass and an Adam step), so this bound holds for any implementation that keeps its maths.

Variants are interleaved (in one order, then the reverse) and medians reported, because a shared
machine's load drifts; each repeat's value is kept in the JSON. ``--paper-beta`` runs PPO-KGRL with the
authors' published settings exactly: the preset's hyperparameters are rl-starter-files', which their code
uses, and only beta differs (``beta: one``, as in the paper, instead of the preset's ``norm``).

With ``--authors-code PATH`` (a checkout of the authors' repository), the authors' own code runs in the same
interleaved turns: ``authors_kian``, their KIAN (PPO-KGRL's model), and ``authors_ppo``, their PPO's network,
each on torch-ac's ``PPOAlgo`` with their train.py's defaults and as many envs (their ``ParallelEnv``: a worker
process per env but the first), under today's Gymnasium and MiniGrid through kgrl's adapter
(:mod:`benchmarks.authors_adapter`). The ``_over_authors`` ratios divide by their KIAN's rate in this run;
without ``--authors-code`` there are none.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from typing import Any

import numpy as np

from benchmarks.common import DOORKEY_8, add_output_arguments, build, median, print_table, set_threads, write_result
from kgrl.budget import cap_frames

PPO_VARIANTS = (
    "raw",
    "raw_shm",
    "ppo",
    "ppo_shm",
    "kgrl_dummy",
    "kgrl",
    "kgrl_pipelined",
    "kgrl_threads1",
    "kgrl_fast",
    "ppo_torchpool",
    "kgrl_sb3",
)
DEFAULT_VARIANTS = PPO_VARIANTS[:-2]
# The throughput targets for kgrl train's default, as ratios of this run's medians (paired): at least these.
TARGETS = {"kgrl_over_ppo": 1.1, "kgrl_over_raw_env": 0.6, "kgrl_over_authors": 2.0}
AUTHORS_VARIANTS = {"authors_kian": "kian", "authors_ppo": "original"}  # with --authors-code: their train.py's --model
LABELS = {
    "raw": "raw env, DummyVecEnv (random actions)",
    "raw_shm": "raw env, SharedMemoryVecEnv (random actions)",
    "ppo": "PPO (SB3, DummyVecEnv)",
    "ppo_shm": "PPO (SB3, SharedMemoryVecEnv)",
    "kgrl_dummy": "PPO-KGRL, --vec-env dummy",
    "kgrl": "PPO-KGRL (kgrl train's default: vec_env auto)",
    "kgrl_pipelined": "PPO-KGRL, --vec-env shm_pipelined (double-buffered rollouts)",
    "kgrl_threads1": "PPO-KGRL, --train-threads 1 (the update on one core)",
    "kgrl_fast": "PPO-KGRL, --compile --train-threads 2",
    "ppo_torchpool": "PPO (SB3, DummyVecEnv), torch's MaxPool2d",
    "kgrl_sb3": "PPO-KGRL on SB3's PPO (knowledge in every epoch)",
    "authors_kian": "the authors' KIAN (their code, torch-ac)",
    "authors_ppo": "the authors' PPO (their code, torch-ac)",
    "sac": "SAC (FetchReach, HER)",
    "sac_kgrl": "SAC-KGRL + inner_sac (FetchReach, HER)",
    "sac_kgrl_shared": "SAC-KGRL + inner_sac, inner_batch shared",
    "sac_kgrl_paper": "SAC-KGRL, inner_sac off (the paper's method)",
}


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    add_output_arguments(p)
    p.add_argument("--env", default=DOORKEY_8, help="MiniGrid env id")
    p.add_argument(
        "--frames",
        type=int,
        default=32_768,
        help="training frames per repeat (multiple of 2048; KGRL_MAX_FRAMES caps it)",
    )
    p.add_argument("--repeats", type=int, default=3, help="interleaved repeats; medians are reported")
    p.add_argument("--n-envs", type=int, default=16, help="envs in the vec env")
    p.add_argument(
        "--variants",
        nargs="+",
        default=list(DEFAULT_VARIANTS),
        choices=PPO_VARIANTS,
        help="which PPO variants to run (default: all but ppo_torchpool and kgrl_sb3)",
    )
    p.add_argument(
        "--knowledge",
        nargs="+",
        default=None,
        help="PPO-KGRL's knowledge (default: the preset's three rules), e.g. an exported agent's .kgrl file",
    )
    p.add_argument(
        "--paper-beta",
        action="store_true",
        help="PPO-KGRL with beta: one, the paper's and the authors' code's setting (the preset's is norm); "
        "with it every hyperparameter is the authors' published one",
    )
    p.add_argument(
        "--authors-code",
        default=None,
        metavar="PATH",
        help="a checkout of the authors' repository (github.com/Pascalson/KGRL): also run their KIAN and their "
        "PPO, interleaved with the rest",
    )
    p.add_argument("--sac", action="store_true", help="also SAC-KGRL (inner_sac) vs SAC on FetchReach")
    p.add_argument("--sac-steps", type=int, default=600, help="SAC steps per repeat, updates on")


def raw_env_fps(env_id: str, frames: int, n_envs: int, seed: int = 0, vec_env: str = "dummy") -> float:
    """Frames/s of random actions through kgrl's vec env (Monitor and ``vec_env``), no model."""
    from kgrl.envs import make_env

    env = make_env(env_id, n_envs=n_envs, seed=seed, vec_env=vec_env)
    try:
        rng = np.random.default_rng(seed)
        env.reset()
        steps = max(frames // n_envs, 1)
        actions = rng.integers(0, env.action_space.n, size=(steps, n_envs))
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        elapsed = time.perf_counter() - start
    finally:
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


def with_torch_pooling(model: Any) -> Any:
    """``model`` with ``torch.nn.MaxPool2d(2)`` wherever its CNN has kgrl's ``MaxPool2x2``."""
    import torch

    from kgrl.nn.extractors import MaxPool2x2

    for module in model.policy.modules():
        for name, child in module.named_children():
            if isinstance(child, MaxPool2x2):
                setattr(module, name, torch.nn.MaxPool2d(2))
    return model


def build_variant(name: str, args: argparse.Namespace) -> Any:
    """The model a PPO variant trains (None for the raw-env variants)."""
    if name.startswith("raw"):
        return None
    if name.startswith("ppo"):
        model = build(args.env, "rl", n_envs=args.n_envs, vec_env="shm" if name == "ppo_shm" else "dummy")
        return with_torch_pooling(model) if name == "ppo_torchpool" else model
    kgrl: dict[str, Any] = {"n_envs": args.n_envs, "knowledge": args.knowledge}
    if args.paper_beta:
        kgrl["policy_kwargs"] = {"beta": "one"}
    if name in ("kgrl_dummy", "kgrl_sb3"):
        kgrl["vec_env"] = "dummy"
    if name == "kgrl_pipelined":
        kgrl["vec_env"] = "shm_pipelined"
    if name == "kgrl_threads1":
        kgrl["train_threads"] = 1
    if name == "kgrl_fast":
        kgrl.update(compile=True, train_threads=2)
    if name == "kgrl_sb3":
        return on_sb3_ppo(build(args.env, "kgrl", **kgrl))
    return build(args.env, "kgrl", **kgrl)


def sac_models() -> dict[str, Any]:
    """Plain SAC and SAC-KGRL (inner_sac, the preset's handover) on FetchReach-v4, as ``kgrl train`` builds
    them, each past the preset's warm-up (``learning_starts``) so that every timed step updates."""
    models = {"sac": build("FetchReach-v4", "rl", n_envs=None, algo="sac")}
    models["sac_kgrl"] = build("FetchReach-v4", "kgrl", n_envs=None, algo="sac")
    shared = {"inner_batch": "shared"}
    models["sac_kgrl_shared"] = build("FetchReach-v4", "kgrl", n_envs=None, algo="sac", algo_kwargs=shared)
    models["sac_kgrl_paper"] = build("FetchReach-v4", "kgrl", n_envs=None, algo="sac", inner_sac=False)
    for m in models.values():
        m.learn(m.learning_starts + 200, reset_num_timesteps=False)
    return models


def inner_step_seconds(model: Any, steps: int, shared: bool = False) -> float:
    """Seconds per inner-policy step of an InnerPolicySAC model, timed alone: on a fresh replay batch
    each, or (``shared``) on one batch drawn beforehand, as ``inner_batch: shared`` hands SAC's over."""
    batch = model.replay_buffer.sample(model.batch_size, env=model.get_vec_normalize_env()) if shared else None
    model.policy.set_training_mode(True)
    start = time.perf_counter()
    for _ in range(steps):
        model.inner_step(model.batch_size, batch)
    return (time.perf_counter() - start) / steps


def phases(model: Any, repeats: int) -> dict[str, list[float]]:
    """Where a PPO-KGRL model's time goes, in ms: one rollout (``collect_rollouts``, every env stepped and
    every action drawn), one update (``train``), and one forward pass of the policy on a batch of every env's
    observations and on half of them (what the double-buffered rollout runs twice a step)."""
    import torch as th
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import obs_as_tensor

    out: dict[str, list[float]] = {"rollout_ms": [], "update_ms": [], "forward_all_ms": [], "forward_half_ms": []}
    callback = CallbackList([])
    callback.init_callback(model)
    n = model.n_envs
    for _ in range(repeats):
        start = time.perf_counter()
        model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)
        out["rollout_ms"].append(1000 * (time.perf_counter() - start))
        start = time.perf_counter()
        model.train()
        out["update_ms"].append(1000 * (time.perf_counter() - start))
        obs = obs_as_tensor(model._last_obs, model.device)
        for key, rows in (("forward_all_ms", n), ("forward_half_ms", max(1, n // 2))):
            part = obs[:rows]
            with th.inference_mode():
                model.policy(part)  # warm
                start = time.perf_counter()
                for _ in range(model.n_steps):
                    model.policy(part)
            out[key].append(1000 * (time.perf_counter() - start) / model.n_steps)
    return out


def verdicts(out_ratios: dict[str, float]) -> dict[str, str]:
    """Each target of :data:`TARGETS` against its paired ratio: met, or missed by how much."""
    said = {}
    for name, target in TARGETS.items():
        value = out_ratios.get(f"{name}_paired")
        if value is not None:
            said[name] = f"{value:.3f} against >= {target:g}: {'met' if value >= target else 'missed'}"
    return said


def _interleaved(names: list[str], repeats: int, measure: Any) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {n: [] for n in names}
    for r in range(repeats):
        for name in names if r % 2 == 0 else names[::-1]:
            out[name].append(measure(name, r))
        done = ", ".join(f"{k} {v[-1]:.0f}" for k, v in out.items())
        print(f"repeat {r + 1}/{repeats}: {done}", flush=True)
    return out


def ratios(
    med: dict[str, float], fps: dict[str, list[float]], inner_ms: dict[str, float] | None = None
) -> dict[str, float]:
    """The targets' ratios, for every variant present (``paired``: the median of same-repeat ratios).

    :param inner_ms: ``inner_step_{fresh,shared}_ms``, the inner step timed alone (medians), for the bound.
    """
    out: dict[str, float] = {}

    def put(name: str, a: str, b: str) -> None:
        if a in med and b in med:
            out[name] = med[a] / med[b]
            out[name + "_paired"] = median([x / y for x, y in zip(fps[a], fps[b])])

    # the knowledge's cost: against PPO with the same network and env pipeline (target >= 0.97)
    put("kgrl_dummy_over_ppo", "kgrl_dummy", "ppo")
    put("kgrl_over_ppo_shm", "kgrl", "ppo_shm")
    for k in ("kgrl", "kgrl_pipelined", "kgrl_threads1", "kgrl_fast"):
        put(f"{k}_over_ppo", k, "ppo")  # against plain SB3 PPO as SB3 runs it (DummyVecEnv)
    put("kgrl_pipelined_over_kgrl", "kgrl_pipelined", "kgrl")  # double-buffered against the sequential pipeline
    put("kgrl_over_kgrl_threads1", "kgrl", "kgrl_threads1")  # the update on both cores against one
    for k in ("kgrl_dummy", "kgrl", "kgrl_pipelined", "kgrl_fast"):
        put(f"{k}_over_raw_env", k, "raw")  # target >= 0.6
        put(f"{k}_over_authors", k, "authors_kian")  # against the authors' KIAN, in this run
    put("ppo_over_authors_ppo", "ppo", "authors_ppo")
    put("authors_kian_over_authors_ppo", "authors_kian", "authors_ppo")  # the knowledge's cost in their code
    put("ppo_over_raw_env", "ppo", "raw")
    put("ppo_over_ppo_torchpool", "ppo", "ppo_torchpool")
    put("kgrl_over_raw_shm", "kgrl", "raw_shm")
    put("raw_shm_over_raw", "raw_shm", "raw")
    put("kgrl_dummy_over_kgrl_sb3", "kgrl_dummy", "kgrl_sb3")
    put("sac_kgrl_over_sac", "sac_kgrl", "sac")  # target >= 0.8
    put("sac_kgrl_shared_over_sac", "sac_kgrl_shared", "sac")
    put("sac_kgrl_paper_over_sac", "sac_kgrl_paper", "sac")
    for kind in ("fresh", "shared"):
        inner = (inner_ms or {}).get(f"inner_step_{kind}_ms")
        if inner is not None and "sac" in med:  # SAC's step time over SAC's plus the inner step's
            out[f"sac_kgrl_bound_{kind}"] = (1 / med["sac"]) / (1 / med["sac"] + inner / 1000)
    return out


def authors_trainers(args: argparse.Namespace, stack: contextlib.ExitStack) -> dict[str, Any]:
    """The authors' KIAN and PPO (``--authors-code``), built as their train.py builds them, warmed up by one
    update; their env workers end when ``stack`` closes. None without ``--authors-code``."""
    if not args.authors_code:
        return {}
    from benchmarks.authors_adapter import AuthorsTrainer, authors_code

    folder = stack.enter_context(authors_code(args.authors_code))
    trainers = {}
    for name, model in AUTHORS_VARIANTS.items():
        trainer = AuthorsTrainer(folder, args.env, model=model, procs=args.n_envs, seed=0)
        stack.callback(trainer.close)
        trainer.train(1)  # warm-up: one update, as the models' first rollout
        trainers[name] = trainer
    return trainers


def authors_fps(trainer: Any, frames: int) -> float:
    """Frames/s of the authors' training (collect, then update, as their train.py's loop) over ``frames``."""
    start = time.perf_counter()
    done = trainer.train(frames)
    return done / (time.perf_counter() - start)


def run(args: argparse.Namespace) -> dict[str, Any]:
    set_threads(args.threads)
    args.frames = cap_frames(args.frames)
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> dict[str, Any]:
    names = [n for n in PPO_VARIANTS if n in args.variants]
    models = {n: build_variant(n, args) for n in names}
    for m in models.values():  # warm-up: first rollout, allocator, lazy imports, the compiled forward
        if m is not None:
            m.learn(m.n_steps * m.n_envs, reset_num_timesteps=False)
    authors = authors_trainers(args, stack)
    names += list(authors)

    def measure(name: str, r: int) -> float:
        if name.startswith("raw"):
            return raw_env_fps(args.env, args.frames, args.n_envs, seed=r, vec_env="shm" if "shm" in name else "dummy")
        if name in authors:
            return authors_fps(authors[name], args.frames)
        return train_fps(models[name], args.frames)

    fps = _interleaved(names, args.repeats, measure)
    profile = phases(models["kgrl"], args.repeats) if models.get("kgrl") is not None else {}
    inner_ms: dict[str, list[float]] = {}  # the inner step timed alone (with --sac)
    for m in models.values():
        if m is not None:
            m.env.close()
    stack.close()  # the authors' env workers
    if args.sac:
        sac = sac_models()

        def measure_sac(name: str, r: int) -> float:
            return train_fps(sac[name], args.sac_steps)

        fps.update(_interleaved(list(sac), args.repeats, measure_sac))
        for kind in ("fresh", "shared"):
            inner_ms[f"inner_step_{kind}_ms"] = [
                1000 * inner_step_seconds(sac["sac_kgrl"], args.sac_steps, shared=kind == "shared")
                for _ in range(args.repeats)
            ]
        for m in sac.values():
            m.env.close()
    med = {k: median(v) for k, v in fps.items()}
    inner_med = {k: median(v) for k, v in inner_ms.items()}
    out_ratios = ratios(med, fps, inner_med)
    beta = ", beta one (the authors' settings)" if args.paper_beta else ""
    print_table(
        f"Training throughput on {args.env}, {args.n_envs} envs, {args.frames} frames x {args.repeats}{beta} "
        f"(torch threads {args.threads or 'default'})"
        + (f"; SAC: FetchReach, {args.sac_steps} steps" if args.sac else ""),
        ["variant", "median frames/s", "per repeat"],
        [[LABELS[k], med[k], " ".join(f"{x:.0f}" for x in v)] for k, v in fps.items()],
    )
    print_table(
        "Ratios (of medians; _paired: median of same-repeat ratios"
        + ("; _over_authors: against the authors' KIAN in this run)" if authors else ")"),
        ["ratio", "value"],
        [[k, v] for k, v in out_ratios.items()],
    )
    said = verdicts(out_ratios)
    if said:
        print_table("Targets (paired ratios)", ["target", "verdict"], [[k, v] for k, v in said.items()])
    if profile:
        print_table(
            "Where PPO-KGRL's time goes (kgrl train's default; ms, medians)",
            ["phase", "median ms", "per repeat"],
            [[k, median(v), " ".join(f"{x:.2f}" for x in v)] for k, v in profile.items()],
        )
    if inner_ms:
        print_table(
            "SAC-KGRL's inner step timed alone (ms; fresh: its own replay sample, shared: SAC's batch)",
            ["step", "median ms", "per repeat"],
            [[k, inner_med[k], " ".join(f"{x:.2f}" for x in v)] for k, v in inner_ms.items()],
        )
    settings = {k: v for k, v in vars(args).items() if k not in ("func", "action", "results_dir")}
    result = {"settings": settings, "fps": fps, "median_fps": med, "ratios": out_ratios, "targets": said}
    if profile:
        result["phases_ms"] = profile
    if inner_ms:
        result["inner_step_ms"] = inner_ms
    if authors:
        from benchmarks.authors_adapter import AUTHORS_REPO, CHANGES, commit_of

        result["authors_code"] = {"repository": AUTHORS_REPO, "commit": commit_of(args.authors_code)}
        result["authors_code"]["changes"] = list(CHANGES)
    path = write_result("throughput", result, args.results_dir)
    print(f"\nwrote {path}")
    return {"median_fps": med, "ratios": out_ratios}
