"""Run configuration: presets (YAML, keyed by env id) merged with a config file and flags."""

from __future__ import annotations

import copy
import dataclasses
import typing
from collections.abc import Callable, Collection, Mapping
from fnmatch import fnmatch
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from kgrl.algos import SB3_ALGORITHMS
from kgrl.algos.base import DEFAULT_BC_COEF
from kgrl.envs import EnvSpec
from kgrl.errors import ConfigError
from kgrl.experiments.methods import METHODS, find_method, method_of, methods_help
from kgrl.policies.sac import ENTROPY_OF

ALGOS = tuple(SB3_ALGORITHMS)
DEFAULT_ENV = "MiniGrid-DoorKey-5x5-v0"  # what `kgrl train` trains with no --env (its preset: PPO-KGRL, 3 rules)
# A profile other than kgrl's is presets/<name>.yml on top of the presets (docs/differences.md); by name, what it is.
PROFILES = {
    "kgrl": "kgrl's defaults",
    "paper": "the paper's method as its text states it, with the authors' published settings",
    "authors": "the paper's method as the authors' released code sets it",
}
PPO_SEMANTICS = ("sb3", "torch_ac")


@dataclasses.dataclass
class EnvSettings:
    """How the run's envs are made and stepped."""

    n_envs: int = dataclasses.field(default=16, metadata={"help": "parallel envs", "default_text": "the preset's"})
    vec_env: str = dataclasses.field(
        default="auto",
        metadata={
            "help": "how the envs step: dummy (one process), subproc (a process per env), shm (shared memory, a "
            "slice per core), shm_pipelined (shm with every slice in a worker; kgrl's PPO acts on one slice while "
            "the others step) or auto",
            "choices": ("auto", "dummy", "subproc", "shm", "shm_pipelined"),
        },
    )
    view_size: int = dataclasses.field(default=7, metadata={"help": "MiniGrid agent view size (odd, >= 3)"})
    goal_scale: float = dataclasses.field(default=1.0, metadata={"help": "Fetch goal-range scale (paper Figure 7)"})
    time_feature: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "append the episode's remaining time, 1 - t/T, to the observation (as the authors' Fetch configs)",
            "default_text": "the preset's",
        },
    )


@dataclasses.dataclass
class EvalSettings:
    """How the run is evaluated, during training and after."""

    eval_episodes: int = dataclasses.field(default=100, metadata={"help": "evaluation episodes after training"})
    eval_every: int = dataclasses.field(
        default=0,
        metadata={
            "help": "also evaluate every N frames during training, on envs of its own, into RUN_DIR/evaluations.jsonl "
            "(0: only after training)"
        },
    )
    eval_curve_episodes: int = dataclasses.field(
        default=10, metadata={"help": "episodes of each evaluation during training (--eval-every)"}
    )
    deterministic_eval: bool | None = dataclasses.field(
        default=None,
        metadata={
            "help": "greedy evaluation (None: greedy, as SB3's evaluate_policy; the MiniGrid presets sample, as "
            "rl-starter-files evaluates)",
            "default_text": "the preset's",
        },
    )


@dataclasses.dataclass
class CheckpointSettings:
    """When the run writes checkpoints, and how many it keeps."""

    checkpoint_freq: int = dataclasses.field(
        default=0, metadata={"help": "also write a checkpoint every N frames (0: by time only)"}
    )
    checkpoint_minutes: float = dataclasses.field(
        default=10.0,
        metadata={
            "help": "write a checkpoint every N minutes, at the next rollout start (0: by frames only); "
            "one is always written when training starts"
        },
    )
    keep_checkpoints: int = dataclasses.field(default=3, metadata={"help": "checkpoints to keep (the newest)"})


@dataclasses.dataclass
class ComputeSettings:
    """Where torch runs, and with how many threads. ``compile`` and ``train_threads`` change the rounding, so a run
    with them is not bit for bit the run without."""

    device: str = dataclasses.field(default="auto", metadata={"help": "torch device"})
    threads: int = dataclasses.field(default=1, metadata={"help": "torch intra-op threads (0: torch's default)"})
    compile: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "PPO-KGRL: act in the rollouts with torch.compile (needs a C++ compiler; not bit for bit the run "
            "without)",
        },
    )
    train_threads: int = dataclasses.field(
        default=0,
        metadata={
            "help": "PPO-KGRL: torch threads during PPO's updates (0: 2 where the envs step in worker processes, "
            "vec_env shm, on 2 cores or more, else as --threads; 2 threads round differently from 1)",
        },
    )


@dataclasses.dataclass
class AlgoSettings:
    """The algorithm's: SB3's constructor arguments, and which PPO update runs."""

    ppo_semantics: str = dataclasses.field(
        default="sb3",
        metadata={
            "help": "PPO's update: SB3's, or torch-ac's as the paper's (no advantage normalisation, torch-ac's value "
            "clip, rl-starter-files' initialisation, time-limit ends not bootstrapped)",
            "choices": PPO_SEMANTICS,
            "default_text": "the preset's",
        },
    )
    algo_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict, metadata={"help": "SB3 algorithm kwargs"})


@dataclasses.dataclass
class HeadSettings:
    """The policy's: its constructor arguments (the head's options, :class:`~kgrl.policies.core.HeadOptions`)
    and how SAC's entropy term treats the attention."""

    policy_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict, metadata={"help": "policy kwargs"})
    attention_entropy: bool = dataclasses.field(
        default=True,
        metadata={
            "help": "SAC-KGRL with entropy_of mixture: let SAC's entropy term train the attention too (the paper's "
            "method)",
            "default_text": "the preset's",
        },
    )
    entropy_of: str = dataclasses.field(
        default="mixture",
        metadata={
            "help": "SAC-KGRL: the entropy SAC's temperature is tuned on, the whole mixture's (the paper's) or the "
            "inner policy's (kgrl's, which stays bounded while a knowledge acts)",
            "choices": ENTROPY_OF,
            "default_text": "the preset's",
        },
    )


@dataclasses.dataclass
class MethodExtras:
    """Settings that one method or another reads (the table in :mod:`kgrl.experiments.methods` says which)."""

    bc_coef: float = dataclasses.field(
        default=DEFAULT_BC_COEF,
        metadata={"help": "rl+bc: the behaviour-cloning coefficient (paper A.1.4 and A.2.3: 1e-3)"},
    )
    demo_steps: int = dataclasses.field(
        default=200_000,
        metadata={
            "help": "SAC rl+bc: demonstration steps collected with the knowledge (A.2.3: 2e5 Reach, 1e6 PickAndPlace)",
            "default_text": "the preset's",
        },
    )
    demo_batch_size: int = dataclasses.field(
        default=128, metadata={"help": "SAC rl+bc: demonstrations per gradient step (A.2.3: 128)"}
    )
    demo_cache: str | None = dataclasses.field(
        default=None,
        metadata={
            "help": "SAC rl+bc: directory of cached demonstrations, shared by the seeds of an experiment",
            "default_text": "$KGRL_CACHE/demos, or ~/.cache/kgrl/demos",
        },
    )
    inner_sac: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "SAC-KGRL: also train the inner policy as a SAC actor of its own (kgrl's addition; on in the SAC "
            "presets; off without knowledge)",
            "default_text": "the preset's",
        },
    )
    handover: float = dataclasses.field(
        default=0.0,
        metadata={
            "help": "SAC-KGRL with inner_sac: the fraction of episodes that measure the inner policy and the knowledge "
            "alone, so the inner policy acts only once it scores as well (kgrl's addition; 0: off)",
            "default_text": "the preset's",
        },
    )
    shared_temperature: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "SAC-KGRL with inner_sac: SAC's temperature is the inner step's, tuned on the inner policy's "
            "entropy (kgrl's addition; on in the SAC presets but Fetch's)",
            "default_text": "the preset's",
        },
    )


@dataclasses.dataclass
class RunConfig:
    """Everything that defines a training run; saved as ``config.yaml`` in the run directory.

    What the run is (env, algorithm, method, knowledge, seed, budget) stands at the top; the rest is grouped by
    what it belongs to. Every setting has one name, unique over the groups: the flag (``--eval-every``), a
    key of a flat config file (``eval_every: 0``) or of its group (``evaluation: {eval_every: 0}``).
    """

    env: str = dataclasses.field(default=DEFAULT_ENV, metadata={"help": "Gymnasium env id"})
    algo: str = dataclasses.field(default="ppo", metadata={"help": "algorithm", "choices": ALGOS})
    profile: str = dataclasses.field(
        default="kgrl",
        metadata={
            "help": ", ".join(f"{name} ({what})" for name, what in PROFILES.items()),
            "choices": PROFILES,
        },
    )
    method: str = dataclasses.field(
        default="kgrl",
        metadata={
            "help": methods_help(),
            "choices": METHODS,  # the table itself: a method added to it is a choice too
        },
    )
    knowledge: list[str] = dataclasses.field(
        default_factory=list,
        metadata={
            "help": "knowledge: registered names, module:function, or combinations a+b (first suggestion) and "
            "a|b (union of masks)",
            "default_text": "the env's preset",
        },
    )
    with_source_knowledge: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "an exported agent in the knowledge brings the knowledge it was trained with, each under the key "
            "it learned (the paper's reuse, Figure 5)"
        },
    )
    regulations: list[str] = dataclasses.field(
        default_factory=list,
        metadata={
            "help": "regulations that forbid actions after the attention (method kgrl, PPO or A2C): names or "
            "module:function",
            "default_text": "none",
        },
    )
    timesteps: int = dataclasses.field(
        default=200_000, metadata={"help": "training frames", "default_text": "the preset's"}
    )
    seed: int = dataclasses.field(default=0, metadata={"help": "random seed"})
    init_from: str | None = dataclasses.field(
        default=None, metadata={"help": "the run whose agent this one started from (kgrl train --init)"}
    )
    envs: EnvSettings = dataclasses.field(default_factory=EnvSettings)
    evaluation: EvalSettings = dataclasses.field(default_factory=EvalSettings)
    checkpoints: CheckpointSettings = dataclasses.field(default_factory=CheckpointSettings)
    compute: ComputeSettings = dataclasses.field(default_factory=ComputeSettings)
    algorithm: AlgoSettings = dataclasses.field(default_factory=AlgoSettings)
    head: HeadSettings = dataclasses.field(default_factory=HeadSettings)
    extras: MethodExtras = dataclasses.field(default_factory=MethodExtras)

    def to_dict(self) -> dict[str, Any]:
        """The settings as ``config.yaml`` holds them: what the run is at the top, then a mapping per group."""
        return dataclasses.asdict(self)

    def flat(self) -> dict[str, Any]:
        """Every setting under its one name, no groups (as flags and flat config files name them)."""
        return {name: self.get(name) for name in SETTINGS}

    def get(self, name: str) -> Any:
        """The setting ``name`` (``"eval_every"``), wherever its group keeps it."""
        group = SETTINGS[name].group
        return getattr(getattr(self, group) if group else self, name)

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with the settings named by ``changes`` (their flat names) changed; not validated again."""
        by_group: dict[str | None, dict[str, Any]] = {}
        for name, value in changes.items():
            by_group.setdefault(SETTINGS[name].group, {})[name] = value
        groups = {g: dataclasses.replace(getattr(self, g), **c) for g, c in by_group.items() if g is not None}
        return dataclasses.replace(self, **by_group.get(None, {}), **groups)

    def env_spec(self, env_id: str | None = None) -> EnvSpec:
        """The env the run trains on (or ``env_id`` with the run's env settings)."""
        envs = self.envs
        return EnvSpec(
            env_id or self.env, view_size=envs.view_size, goal_scale=envs.goal_scale, time_feature=envs.time_feature
        )

    @classmethod
    def from_dict(
        cls, data: dict[str, Any], where: str = "config", named: Mapping[str, str] | None = None
    ) -> RunConfig:
        """The config of ``data`` (flat, grouped as :meth:`to_dict` writes it, or a mix), validated (``where``
        and ``named`` as :meth:`validate`'s)."""
        flat = flat_settings(copy.deepcopy(data), where)
        top = {name: value for name, value in flat.items() if SETTINGS[name].group is None}
        groups = {
            group: group_cls(**{n: v for n, v in flat.items() if SETTINGS[n].group == group})
            for group, group_cls in GROUPS.items()
        }
        cfg = cls(**top, **groups)
        cfg.validate(where, named)
        return cfg

    def validate(self, where: str = "config", named: Mapping[str, str] | None = None) -> None:
        """Raise :class:`ConfigError` for a setting out of range or one that does not fit the others. A
        message names a setting as ``named`` has it (``{"method": "--method"}`` where the user typed the
        flag), else as the key in ``where`` (the config file, or the preset)."""
        said = settings_said(where, named)
        if self.algo not in ALGOS:
            raise ConfigError(f"{said('algo')} must be one of {', '.join(ALGOS)}, got '{self.algo}'")
        if self.profile not in PROFILES:
            raise ConfigError(f"{said('profile')} must be one of {', '.join(PROFILES)}, got '{self.profile}'")
        semantics = self.algorithm.ppo_semantics
        if semantics not in PPO_SEMANTICS:
            raise ConfigError(f"{said('ppo_semantics')} must be one of {', '.join(PPO_SEMANTICS)}, got '{semantics}'")
        if semantics != "sb3" and self.algo != "ppo":
            raise ConfigError(f"{said('ppo_semantics')} {semantics} is PPO's update; it needs algo ppo (--algo ppo)")
        method = find_method(self.method)
        if method is None:
            raise ConfigError(f"{said('method')} must be one of {', '.join(METHODS)}, got '{self.method}'")
        # timesteps too, where the method trains: Method.validate checks it.
        positive = ("n_envs", "eval_episodes", "eval_curve_episodes", "keep_checkpoints")
        for name in (*positive, "demo_steps", "demo_batch_size"):
            if int(self.get(name)) <= 0:
                raise ConfigError(f"{said(name)} must be > 0, got {self.get(name)}")
        if self.extras.bc_coef < 0:
            raise ConfigError(f"{said('bc_coef')} must be >= 0, got {self.extras.bc_coef}")
        if self.evaluation.eval_every < 0:
            raise ConfigError(f"{said('eval_every')} must be >= 0, got {self.evaluation.eval_every}")
        for name in ("checkpoint_freq", "checkpoint_minutes"):
            if self.get(name) < 0:
                raise ConfigError(f"{said(name)} must be >= 0, got {self.get(name)}")
        if self.extras.inner_sac and self.algo != "sac":
            raise ConfigError(
                f"{said('inner_sac')} trains SAC-KGRL's inner policy; it needs algo sac (--algo sac), not {self.algo}"
            )
        if self.compute.train_threads < 0:
            raise ConfigError(f"{said('train_threads')} must be >= 0, got {self.compute.train_threads}")
        if self.head.entropy_of not in ENTROPY_OF:
            raise ConfigError(
                f"{said('entropy_of')} must be one of {', '.join(ENTROPY_OF)}, got '{self.head.entropy_of}'"
            )
        if not 0.0 <= self.extras.handover < 0.5:
            raise ConfigError(f"{said('handover')} is a fraction of episodes in [0, 0.5), got {self.extras.handover}")
        if not isinstance(self.knowledge, list):
            raise ConfigError(f"{said('knowledge')} must be a list of names, got {self.knowledge!r}")
        if not isinstance(self.regulations, list):
            raise ConfigError(f"{said('regulations')} must be a list of names, got {self.regulations!r}")
        method.validate(self, said)


class Setting(NamedTuple):
    """One setting of :class:`RunConfig`: its group's attribute (None at the top), field and type."""

    group: str | None
    field: dataclasses.Field[Any]
    hint: Any


def _settings() -> tuple[dict[str, type], dict[str, Setting]]:
    groups: dict[str, type] = {}
    settings: dict[str, Setting] = {}
    top_hints = typing.get_type_hints(RunConfig)
    for f in dataclasses.fields(RunConfig):
        hint = top_hints[f.name]
        if dataclasses.is_dataclass(hint):
            groups[f.name] = hint
            hints = typing.get_type_hints(hint)
            settings.update({g.name: Setting(f.name, g, hints[g.name]) for g in dataclasses.fields(hint)})
        else:
            settings[f.name] = Setting(None, f, hint)
    return groups, settings


# The groups by attribute (``evaluation``: EvalSettings) and every setting by its one name.
GROUPS, SETTINGS = _settings()


def default_setting(name: str) -> Any:
    """The default of setting ``name`` when neither preset nor user sets it."""
    f = SETTINGS[name].field
    return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[operator]


def flat_settings(data: Mapping[str, Any], where: str = "config") -> dict[str, Any]:
    """``data``'s settings under their flat names: a group's mapping (``evaluation: {eval_every: 0}``) opened,
    a flat key (``eval_every: 0``, as every config before the groups) kept. Unknown keys, a group that is not a
    mapping, a setting under another group's key, or one given twice raise :class:`ConfigError`."""
    flat: dict[str, Any] = {}
    unknown: list[str] = []

    def put(name: str, value: Any, said: str) -> None:
        if name not in SETTINGS:
            unknown.append(said)
        elif name in flat:
            raise ConfigError(f"{where}: {name} is given twice; keep one")
        else:
            flat[name] = value

    for key, value in data.items():
        if key in GROUPS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}: {key} is a group of settings; it must be a mapping, got {value!r}")
            for name, inner in value.items():
                home = SETTINGS[name].group if name in SETTINGS else key
                if home != key:
                    there = f"it belongs in {home}" if home else "it stands at the top"
                    raise ConfigError(f"{where}: {key}.{name}: {name} is not one of {key}'s settings; {there}")
                put(name, inner, f"{key}.{name}")
        else:
            put(key, value, key)
    if unknown:
        raise ConfigError(
            f"{where}: unknown key(s) {', '.join(unknown)}; known keys: {', '.join(sorted(SETTINGS))}, "
            f"each at the top or in its group ({', '.join(GROUPS)})"
        )
    return flat


def flag(name: str) -> str:
    """The command-line flag of setting ``name`` (``kgrl train --NAME``)."""
    return "--" + name.replace("_", "-")


def settings_said(where: str, named: Mapping[str, str] | None = None) -> Callable[[str], str]:
    """How an error message opens on setting ``name``: as ``named`` names it, else ``WHERE: name``."""
    named = named or {}
    return lambda name: named.get(name, f"{where}: {name}")


def settings_named(
    file_keys: Collection[str], config_file: Any, overrides: Collection[str], flags: Collection[str]
) -> dict[str, str]:
    """How messages name each setting by where its value came from: ``FILE: name`` for a key of the config
    file, ``name`` for an override given in code, ``--name`` for a flag the user typed (later wins)."""
    named = {k: f"{config_file}: {k}" for k in file_keys}
    named.update({k: k for k in overrides})
    named.update({k: flag(k) for k in flags})
    return named


def method_label(cfg: RunConfig) -> str:
    """The method as the paper names it: PPO, PPO-KGRL, PPO-BC, SAC-BC, BC, PPO-A2T, ..."""
    return method_of(cfg).label(cfg.algo)


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"config file '{path}' is not valid YAML: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping of keys to values")
    return data


def _lookup(table: dict[str, Any], env_id: str) -> dict[str, Any]:
    """``default``, then the glob patterns that match ``env_id``, then its own entry."""
    merged = dict(table.get("default", {}))
    for pattern, entry in table.items():
        if pattern not in ("default", env_id) and any(c in pattern for c in "*?[") and fnmatch(env_id, pattern):
            merged = _deep_merge(merged, entry)
    return _deep_merge(merged, table.get(env_id, {}))


def _preset_file(name: str) -> dict[str, Any]:
    return yaml.safe_load(resources.files("kgrl.experiments").joinpath("presets").joinpath(name).read_text()) or {}


def preset(algo: str, env_id: str, profile: str = "kgrl") -> dict[str, Any]:
    """The preset for ``algo`` on ``env_id``: ``default``, then matching glob patterns, then the env's own;
    for another profile, ``presets/<profile>.yml``'s entries for the algo, looked up the same way, on top."""
    if algo not in ALGOS:
        raise ConfigError(f"algo must be one of {', '.join(ALGOS)}, got '{algo}'")
    if profile not in PROFILES:
        raise ConfigError(f"profile must be one of {', '.join(PROFILES)}, got '{profile}'")
    merged = _lookup(_preset_file(f"{algo}.yml"), env_id)
    if profile != "kgrl":
        merged = _deep_merge(merged, _lookup(_preset_file(f"{profile}.yml").get(algo, {}), env_id))
        merged["profile"] = profile
    return merged


def resolve_config(
    env: str | None = None,
    algo: str | None = None,
    config_file: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    base: dict[str, Any] | None = None,
    flags: Collection[str] = (),
) -> RunConfig:
    """Preset (by algo and env) <- ``base`` (another run's settings) <- config file <- overrides (flags);
    later wins. ``flags``: the settings the user typed as command-line flags (``algo`` for ``--algo``, ...),
    so that an error about one names the flag."""
    # Each source flat (a config file may group its settings), so that one merge serves them all.
    from_file = flat_settings(read_yaml(config_file), str(config_file)) if config_file else {}
    base = flat_settings(base, "the run to start from") if base else None
    file_data = _deep_merge(base or {}, from_file)
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    where = str(config_file or "preset")
    named = settings_named(from_file, config_file, overrides, flags)
    said = settings_said(where, named)
    env_id = env or overrides.get("env") or file_data.get("env") or default_setting("env")
    algo_name = algo or overrides.get("algo") or file_data.get("algo") or default_setting("algo")
    profile = overrides.get("profile") or file_data.get("profile") or default_setting("profile")
    if base and base.get("profile", default_setting("profile")) != profile:
        # The other run's settings (its network among them) are its profile's: they would override the new one's.
        raise ConfigError(
            f"the run to start from was trained under profile {base.get('profile', default_setting('profile'))}, not "
            f"{profile}; start a new run for profile {profile}, or keep the run's profile"
        )
    if algo_name not in ALGOS:
        raise ConfigError(f"{said('algo')} must be one of {', '.join(ALGOS)}, got '{algo_name}'")
    if profile not in PROFILES:
        raise ConfigError(f"{said('profile')} must be one of {', '.join(PROFILES)}, got '{profile}'")
    merged = _deep_merge(preset(algo_name, env_id, profile), file_data)
    merged = _deep_merge(merged, overrides)
    merged["env"], merged["algo"] = env_id, algo_name
    method = find_method(merged.get("method"))  # None for a name the table lacks: validation says so below
    if method is not None and not method.uses_knowledge:
        merged["knowledge"] = []
    if merged.get("with_source_knowledge") and merged.get("knowledge"):
        from kgrl.knowledge.resolve import with_source_knowledge

        merged["knowledge"] = with_source_knowledge(merged["knowledge"])
    if method is None or not method.inner_sac or not merged.get("knowledge"):
        # SAC-KGRL's own, where it attends over knowledge: without any, the mixture is the inner policy alone,
        # which SAC's own actor step already trains.
        merged["inner_sac"] = False
    if not merged.get("inner_sac"):
        # inner_sac's own settings: one given explicitly is refused, the preset's is turned off.
        owners = ", ".join(f"method {m.name}" for m in METHODS.values() if m.inner_sac)
        for key, off, what in (
            ("handover", 0.0, "measures and trains the inner policy apart"),
            ("shared_temperature", False, "gives SAC the inner step's temperature"),
        ):
            if (key in overrides or key in file_data) and merged.get(key):
                raise ConfigError(
                    f"{said(key)} {merged[key]} {what}: it needs inner_sac "
                    f"({owners}, algo sac, at least one knowledge, --inner-sac)"
                )
            merged[key] = off
    if method is not None and not method.trains:
        merged["timesteps"] = 0  # the knowledge acts; nothing is trained
    return RunConfig.from_dict(merged, where=where, named=named)
