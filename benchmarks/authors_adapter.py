"""Run the authors' released MiniGrid code beside kgrl: kgrl's small API adapter, applied at run time.

The authors' repository (https://github.com/Pascalson/KGRL, MIT licence) holds ``minigrid-kgrl``, a copy of
rl-starter-files and torch-ac with their KIAN model. It was written for ``gym==0.21`` and
``gym-minigrid==1.0.2`` and for a GPU. kgrl never copies it into its own repository: a user passes a checkout
(``--authors-code PATH``), and this module makes it run under today's Gymnasium and MiniGrid, changing only
what :data:`CHANGES` lists:

- ``gym``: a module of this adapter's in ``sys.modules`` (their code imports ``gym`` in three files).
  ``gym.make`` wraps ``gymnasium.make`` in :class:`OldGymEnv`, which speaks the old API their code calls:
  ``seed(s)`` seeds the next reset, ``reset()`` returns the observation only, ``step`` returns
  ``(obs, reward, done, info)`` with ``done = terminated or truncated``, and the observation space has
  ``image`` only (their preprocessor accepts a MiniGrid dict space only if ``image`` is its one key, as
  ``gym-minigrid`` 1.0.2 declared it; the observations keep ``mission``, which it reads). ``gym.Env`` and
  ``gym.spaces`` are Gymnasium's.
- ``gym_minigrid``: the ``minigrid`` package (``gym-minigrid`` was renamed ``minigrid``).
- ``tensorboardX`` (their train.py's logger): ``torch.utils.tensorboard`` where tensorboardX is not installed;
  both have the ``SummaryWriter`` with ``add_scalar`` that train.py uses.
- ``models/external_knowledge.py``: their one hard-coded ``device='cuda:0'`` (the rules' output tensor)
  becomes ``device=obs.image.device``, the device of the observation the rules read. The change is made on a
  copy of their ``minigrid-kgrl`` folder in a temporary folder; their checkout is only read.

Nothing else of theirs changes: their model, torch-ac's PPO, their train.py's loop and defaults run as
they are. ``python -m benchmarks authors_adapter run --authors-code PATH --snapshots DIR -- ARGS`` runs
their ``scripts/train.py ARGS`` that way (what ``benchmarks.authors_code learn`` calls, one process a seed),
and saves the model after the updates it is asked to keep, for evaluation after training.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib
import importlib.util
import io
import multiprocessing
import os
import runpy
import shutil
import sys
import tempfile
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium

from benchmarks.harness import alias_main

AUTHORS_REPO = "https://github.com/Pascalson/KGRL"
AUTHORS_COMMIT = "34820ab"  # the commit this adapter was written against ("first commit of code for minigrid-kgrl")
FOLDER = "minigrid-kgrl"
TRAIN_SCRIPT = "scripts/train.py"
DEVICE_FILE = "models/external_knowledge.py"
DEVICE_OLD = "device='cuda:0'"
DEVICE_NEW = "device=obs.image.device"
# Their top-level packages, imported from the patched copy: generic names, so nothing else may hold them.
PACKAGES = ("models", "torch_ac", "utils")
REQUIRED = (TRAIN_SCRIPT, DEVICE_FILE, "models/__init__.py", "torch_ac/__init__.py", "utils/__init__.py")
MARK = "__kgrl_authors_adapter__"  # set on the modules this adapter puts in sys.modules
CHANGES = (
    "gym -> the adapter's module: make() wraps gymnasium.make() in OldGymEnv (seed(s) seeds the next reset; "
    "reset() returns the observation only; step() returns (obs, reward, terminated or truncated, info); "
    "observation_space is Dict(image) only); gym.Env and gym.spaces are Gymnasium's",
    "gym_minigrid -> minigrid",
    "tensorboardX -> torch.utils.tensorboard, where tensorboardX is not installed",
    f"{FOLDER}/{DEVICE_FILE}, on a copy in a temporary folder: {DEVICE_OLD} -> {DEVICE_NEW} (its one occurrence)",
)


class AuthorsCodeError(Exception):
    """The authors' code cannot be set up as asked (a missing or unexpected checkout, a name clash)."""


# ------------------------------------------------------------------------------------------ the old gym API


class OldGymEnv:
    """A Gymnasium MiniGrid env with the ``gym==0.21`` API that rl-starter-files' code calls.

    :param env: a Gymnasium env whose observation space is a dict with an ``image`` entry.
    """

    def __init__(self, env: Any):
        self.env = env
        self.observation_space = gymnasium.spaces.Dict({"image": env.observation_space["image"]})
        self.action_space = env.action_space
        self._seed: int | None = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        """The old ``env.seed``: the next reset starts the env's random stream from ``seed``."""
        self._seed = seed
        return [seed]

    def reset(self) -> Any:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None  # later resets continue the stream, as the old API's did after env.seed
        return obs

    def step(self, action: Any) -> tuple[Any, float, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, bool(terminated or truncated), info

    def close(self) -> None:
        self.env.close()


def make(env_id: str, **kwargs: Any) -> OldGymEnv:
    """The old ``gym.make``: a Gymnasium env (MiniGrid's registered) behind :class:`OldGymEnv`."""
    importlib.import_module("minigrid")  # registers the MiniGrid ids with Gymnasium
    return OldGymEnv(gymnasium.make(env_id, **kwargs))


def old_gym_module() -> types.ModuleType:
    """The ``gym`` their code imports: ``make``, ``Env`` and ``spaces``, nothing more."""
    module = types.ModuleType("gym", "kgrl's adapter: the parts of gym==0.21 that rl-starter-files uses")
    module.make = make  # type: ignore[attr-defined]
    module.Env = gymnasium.Env  # type: ignore[attr-defined]
    module.spaces = gymnasium.spaces  # type: ignore[attr-defined]
    setattr(module, MARK, True)
    return module


def install_aliases() -> list[str]:
    """Put ``gym``, ``gym_minigrid`` (and ``tensorboardX`` where it is missing) in ``sys.modules``; return
    the names installed.

    :raises AuthorsCodeError: if this process imported a real ``gym`` already (its users would get ours).
    """
    gym = sys.modules.get("gym")
    if gym is not None and not getattr(gym, MARK, False):
        raise AuthorsCodeError(
            "this process imported the real `gym` already; run the authors' code in a process of its own"
        )
    sys.modules["gym"] = gym or old_gym_module()
    sys.modules["gym_minigrid"] = importlib.import_module("minigrid")
    names = ["gym", "gym_minigrid"]
    if "tensorboardX" not in sys.modules and importlib.util.find_spec("tensorboardX") is None:
        sys.modules["tensorboardX"] = importlib.import_module("torch.utils.tensorboard")
        names.append("tensorboardX")
    return names


# ------------------------------------------------------------------------------------- the patched copy


def find_folder(checkout: str | Path) -> Path:
    """Their ``minigrid-kgrl`` folder in ``checkout`` (the repository's root, or that folder itself).

    :raises AuthorsCodeError: if a file the adapter needs is missing.
    """
    root = Path(checkout)
    folder = root / FOLDER if (root / FOLDER).is_dir() else root
    missing = [name for name in REQUIRED if not (folder / name).is_file()]
    if missing:
        raise AuthorsCodeError(
            f"'{checkout}' is not a checkout of the authors' code (no {FOLDER}/{missing[0]}); clone it with "
            f"`git clone {AUTHORS_REPO}` and pass that folder to --authors-code"
        )
    return folder


def apply_device_fix(path: Path) -> None:
    """Replace the one ``device='cuda:0'`` in ``path`` by the observation's device (``path`` is a copy).

    :raises AuthorsCodeError: if the file does not hold it exactly once (other code than the adapter knows).
    """
    text = path.read_text()
    count = text.count(DEVICE_OLD)
    if count != 1:
        raise AuthorsCodeError(
            f"'{path.name}' holds {DEVICE_OLD} {count} times, not once: the adapter knows commit {AUTHORS_COMMIT} "
            f"of {AUTHORS_REPO}; check that commit out (git checkout {AUTHORS_COMMIT})"
        )
    path.write_text(text.replace(DEVICE_OLD, DEVICE_NEW))


def patched_copy(checkout: str | Path, dest: str | Path) -> Path:
    """Copy their ``minigrid-kgrl`` Python files (links skipped) to ``dest`` and apply the device fix there.

    :param dest: a folder that does not exist yet. Returns it.
    """
    folder = find_folder(checkout)
    dest = Path(dest)
    dest.mkdir(parents=True)
    for path in sorted(folder.rglob("*.py")):  # rglob does not descend into linked folders
        if path.is_symlink() or not path.is_file():
            continue
        target = dest / path.relative_to(folder)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
    apply_device_fix(dest / DEVICE_FILE)
    return dest


def commit_of(checkout: str | Path) -> str | None:
    """The checkout's commit, from git; None where it is not a git checkout."""
    import subprocess

    try:
        proc = subprocess.run(
            ["git", "-C", str(checkout), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


@contextlib.contextmanager
def authors_code(checkout: str | Path) -> Iterator[Path]:
    """Their code importable in this process (aliases installed, the patched copy first on ``sys.path``) while
    the block runs; yields the copy's folder. Their modules stay imported after it."""
    clash = [name for name in PACKAGES if name in sys.modules and not _from_copy(sys.modules[name])]
    if clash:
        raise AuthorsCodeError(
            f"this process imported another module named '{clash[0]}' already; run the authors' code in a "
            "process of its own"
        )
    with tempfile.TemporaryDirectory(prefix="kgrl-authors-code-") as tmp:
        folder = patched_copy(checkout, Path(tmp) / FOLDER)
        install_aliases()
        sys.path.insert(0, str(folder))
        try:
            yield folder
        finally:
            sys.path.remove(str(folder))


def _from_copy(module: types.ModuleType) -> bool:
    """Whether ``module`` was imported from a patched copy that is still there (a block of
    :func:`authors_code` that has not ended)."""
    path = str(getattr(module, "__file__", "") or "")
    return "kgrl-authors-code-" in path and Path(path).is_file()


# ------------------------------------------------------------------------------------ their train.py


def train_defaults(train_py: str | Path) -> dict[str, Any]:
    """Their train.py's argument defaults, read from its source (``parser.add_argument(..., default=...)``)
    without running it: ``{"lr": 0.001, "frames_per_proc": None, ...}``. Defaults that are not literals
    (``10**7``) are left out."""
    tree = ast.parse(Path(train_py).read_text(), filename=str(train_py))
    out: dict[str, Any] = {}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument" and node.args):
            continue
        flag = node.args[0]
        if not (isinstance(flag, ast.Constant) and isinstance(flag.value, str)):
            continue
        for kw in node.keywords:
            if kw.arg == "default":
                with contextlib.suppress(ValueError):
                    out[flag.value.lstrip("-").replace("-", "_")] = ast.literal_eval(kw.value)
    return out


MODELS = ("kian", "original")  # train.py's --model: their KIAN (PPO-KGRL) and their PPO's network


def their_model(defaults: dict[str, Any], env_id: str, model: str, obs_space: Any, action_space: Any) -> Any:
    """Their network as train.py builds it for ``--model kian`` or ``--model original``, with train.py's
    defaults (``defaults``: :func:`train_defaults`); their KIAN reads the knowledge set of ``env_id``."""
    from models import ACKIANModel, ACModel  # type: ignore[import-not-found]

    mem, text = defaults["recurrence"] > 1, defaults["text"]
    if model == "kian":
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its knowledge set when built
            return ACKIANModel(obs_space, action_space, mem, text, kg_set_name=env_id)
    if model == "original":
        return ACModel(obs_space, action_space, mem, text)
    raise AuthorsCodeError(f"model must be one of {', '.join(MODELS)}, got '{model}'")


class AuthorsTrainer:
    """Their model and torch-ac's ``PPOAlgo``, built as their train.py builds them with its defaults, trained
    one update (``procs x frames_per_proc`` frames) at a time: what the throughput benchmark times.

    Call inside :func:`authors_code`. ``PPOAlgo`` starts a worker process per env but the first
    (torch-ac's ``ParallelEnv``); :meth:`close` ends those.

    :param model: ``kian`` (their KIAN, PPO-KGRL's model) or ``original`` (their PPO's model).
    """

    def __init__(self, folder: Path, env_id: str, model: str = "kian", procs: int = 16, seed: int = 0):
        import torch_ac  # type: ignore[import-not-found]
        import utils  # type: ignore[import-not-found]

        d = train_defaults(folder / TRAIN_SCRIPT)
        utils.seed(seed)
        before = set(multiprocessing.active_children())
        envs = [utils.make_env(env_id, seed + 10000 * i) for i in range(procs)]  # train.py's seeds
        obs_space, preprocess = utils.get_obss_preprocessor(envs[0].observation_space)
        acmodel = their_model(d, env_id, model, obs_space, envs[0].action_space)
        acmodel.to(utils.device)
        self.algo = torch_ac.PPOAlgo(  # train.py's call, argument for argument
            envs, acmodel, utils.device, d["frames_per_proc"], d["discount"], d["lr"], d["gae_lambda"],
            d["entropy_coef"], d["value_loss_coef"], d["max_grad_norm"], d["recurrence"], d["optim_eps"],
            d["clip_eps"], d["epochs"], d["batch_size"], preprocess,
        )  # fmt: skip
        self.workers = [p for p in multiprocessing.active_children() if p not in before]
        self.frames_per_update: int = self.algo.num_frames

    def train(self, frames: int) -> int:
        """Train at least ``frames`` frames, in whole updates (as train.py's loop); return the frames trained."""
        updates = max(1, -(-frames // self.frames_per_update))
        for _ in range(updates):
            exps, _ = self.algo.collect_experiences()
            self.algo.update_parameters(exps)
        return updates * self.frames_per_update

    def close(self) -> None:
        """End the env workers this trainer started (torch-ac's ParallelEnv has no close)."""
        for p in self.workers:
            p.terminate()
        for p in self.workers:
            p.join(timeout=10)
        self.workers = []


def recording_algo(base: type, directory: Path, keep: set[int]) -> type:
    """``base`` (torch-ac's PPOAlgo) that also saves the model's weights to ``directory/model_u<N>.pt`` when
    ``N`` updates are done, for each ``N`` in ``keep`` (0: as built). Saving draws no random number, so the
    training is the one train.py runs without it."""
    import torch

    def save(algo: Any) -> None:
        if algo.kgrl_updates in keep:
            path = directory / snapshot_name(algo.kgrl_updates)
            tmp = path.with_name(path.name + ".tmp")
            torch.save(algo.acmodel.state_dict(), tmp)
            os.replace(tmp, path)

    class Recording(base):  # type: ignore[misc,valid-type]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.kgrl_updates = 0
            save(self)

        def update_parameters(self, *args: Any, **kwargs: Any) -> Any:
            logs = super().update_parameters(*args, **kwargs)
            self.kgrl_updates += 1
            save(self)
            return logs

    return Recording


def snapshot_name(updates: int) -> str:
    return f"model_u{updates}.pt"


def load_model(folder: Path, env_id: str, model: str, weights: Path) -> Any:
    """Their model (``kian`` or ``original``) for ``env_id``, built as train.py builds it, with the weights a
    :func:`recording_algo` saved (read with ``weights_only``: tensors, nothing unpickled that could run).
    Call inside :func:`authors_code`."""
    import torch
    import utils

    env = utils.make_env(env_id, 0)
    obs_space, _ = utils.get_obss_preprocessor(env.observation_space)
    acmodel = their_model(train_defaults(folder / TRAIN_SCRIPT), env_id, model, obs_space, env.action_space)
    env.close()
    acmodel.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
    return acmodel.eval()


def their_image(observation: Any) -> Any:
    """kgrl's MiniGrid observations ``(n, 3, W, H)`` as their preprocessor gives MiniGrid's ``image``:
    ``(n, W, H, 3)`` floats."""
    import torch

    return torch.as_tensor(observation, dtype=torch.float).permute(0, 2, 3, 1)


class AuthorsPolicy:
    """Their model as SB3's ``evaluate_policy`` calls a model (``predict``), on kgrl's MiniGrid envs.

    kgrl's envs give MiniGrid's image channel-first, ``(3, W, H)`` (:class:`kgrl.envs.ImageIndexObs`); their
    model reads MiniGrid's ``(W, H, 3)`` as floats, as their preprocessor makes it. Sampled or greedy
    actions, as their ``utils.Agent`` takes them (``dist.sample()``, or the most probable with ``--argmax``).
    """

    def __init__(self, acmodel: Any):
        self.acmodel = acmodel

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> tuple[Any, None]:
        import torch
        from torch_ac import DictList  # type: ignore[import-not-found]

        image = their_image(observation)
        obs = DictList({"image": image})
        with torch.no_grad():
            if self.acmodel.recurrent:  # their Agent's memory: zeros (no LSTM in these models)
                dist = self.acmodel(obs, torch.zeros(len(image), self.acmodel.memory_size))[0]
            else:
                dist = self.acmodel(obs)[0]
        action = dist.probs.argmax(dim=1) if deterministic else dist.sample()
        return action.cpu().numpy(), None


def run_train_script(
    checkout: str | Path, args: list[str], snapshots: Path | None, keep: set[int], threads: int = 1
) -> None:
    """Run their ``scripts/train.py ARGS`` in this process through the adapter (their logs go under
    ``$RL_STORAGE``, as train.py writes them), with ``threads`` torch threads (0: torch's default)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    with authors_code(checkout) as folder:
        import torch_ac

        if snapshots is not None:
            snapshots.mkdir(parents=True, exist_ok=True)
            torch_ac.PPOAlgo = recording_algo(torch_ac.PPOAlgo, snapshots, keep)
        script = folder / TRAIN_SCRIPT
        argv = sys.argv
        sys.argv = [str(script), *args]
        try:
            runpy.run_path(str(script), run_name="__main__")
        finally:
            sys.argv = argv


def add_run_arguments(t: argparse.ArgumentParser) -> None:
    """``run`` (once ``train``): their scripts/train.py through the adapter."""
    t.add_argument("--authors-code", required=True, help=f"a checkout of {AUTHORS_REPO}")
    t.add_argument("--snapshots", type=Path, default=None, help="save the model's weights here (model_u<N>.pt)")
    t.add_argument("--keep", default="", help="the update counts N to save, comma-separated (0: as built)")
    t.add_argument("--threads", type=int, default=1, help="torch intra-op threads (0: torch's default)")
    t.add_argument("train_args", nargs=argparse.REMAINDER, help="-- then their train.py's arguments")


def run(args: argparse.Namespace) -> int:
    rest = args.train_args[1:] if args.train_args[:1] == ["--"] else args.train_args
    keep = {int(x) for x in args.keep.split(",") if x.strip()}
    try:
        run_train_script(args.authors_code, rest, args.snapshots, keep, args.threads)
    except AuthorsCodeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(alias_main("authors_adapter"))
