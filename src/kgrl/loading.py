"""Load a saved model, re-binding its knowledge and its regulations by name, optionally with another
knowledge set."""

from __future__ import annotations

import warnings
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.sac.policies import SACPolicy

from kgrl.algos import ALGORITHMS, SB3_ALGORITHMS, InnerPolicySAC
from kgrl.errors import ConfigError, KnowledgeNotFoundError, RegulationNotFoundError, RunDirError
from kgrl.knowledge.base import Knowledge, unbound
from kgrl.knowledge.regulations import bind_regulation
from kgrl.knowledge.resolve import get_knowledge, spec_names
from kgrl.nn.attention import knowledge_name
from kgrl.policies import policy_knowledge
from kgrl.policies.core import KnowledgeSetMixin


def algo_class(algo: str | type[BaseAlgorithm], data: dict[str, Any] | None = None) -> type[BaseAlgorithm]:
    """The algorithm class for ``algo``, or kgrl's subclass of it that saved ``data``, from the algorithm
    table (:data:`kgrl.algos.ALGORITHMS`): each kgrl class records its key as ``kgrl_algo``.

    An :class:`~kgrl.algos.InnerPolicySAC` saved before it recorded its key is known by the inner
    temperature's target (``inner_target_entropy``) in its data.
    """
    if not isinstance(algo, str):
        return algo
    if algo not in SB3_ALGORITHMS:
        raise ConfigError(f"algo must be one of {', '.join(SB3_ALGORITHMS)}, got '{algo}'")
    if data is not None:
        if data.get("kgrl_algo") in ALGORITHMS:
            return ALGORITHMS[data["kgrl_algo"]]
        if algo == "sac" and "inner_target_entropy" in data:
            return InnerPolicySAC
    return SB3_ALGORITHMS[algo]


def saved_algo(data: dict[str, Any]) -> str | None:
    """Which of SB3's algorithms saved ``data``, as far as it tells: ``"sac"`` for a SAC policy, ``"ppo"``
    where PPO's clip range is saved, ``"a2c"`` for another actor-critic; None if it does not say."""
    policy_class = data.get("policy_class")
    if isinstance(policy_class, type) and issubclass(policy_class, SACPolicy):
        return "sac"
    if "clip_range" in data:
        return "ppo"
    if "n_steps" in data:
        return "a2c"
    return None


def _bind(name: str) -> Knowledge:
    try:
        return get_knowledge(name)
    except KnowledgeNotFoundError as e:
        return unbound(name, str(e))


def _names_with_keys(names: list[str], params: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The knowledge whose keys the saved policy holds: ``(in the keys' saved order, in the set's order)``.

    SB3 saves the algorithm's ``policy_kwargs`` as they were at construction, so a model whose policy
    changed its set (``policy.set_knowledge``) before ``save`` records the old names beside the new keys:
    the keys in the state dict are the truth. The policy is rebuilt with its keys in their saved order,
    since the optimizer's saved state is matched to the parameters by position; the set's own order
    (names kept in their recorded order, then the others) is restored afterwards.
    """
    state = params.get("policy", {})
    keyed = [knowledge_name(k.rsplit(".", 1)[1]) for k in state if ".kgrl.keys.keys." in f".{k}"]
    if not state:
        return names, names
    return keyed, [n for n in names if n in keyed] + [n for n in keyed if n not in names]


def load(
    path: str | Path,
    algo: str | type[BaseAlgorithm] | None = None,
    *,
    knowledge: Sequence[str | Knowledge] | None = None,
    env: Any = None,
    device: str = "auto",
    allow_unbound: bool = False,
    **kwargs: Any,
) -> BaseAlgorithm:
    """Load ``path`` (an SB3 ``.zip``) with its knowledge re-bound by name.

    :param algo: ``"ppo"``, ``"a2c"``, ``"sac"`` (SB3's ``SAC``, or :class:`~kgrl.algos.InnerPolicySAC`
        for a model saved by it) or an SB3 algorithm class; None (the default): the one that saved it.
    :param knowledge: a new knowledge set (None: the saved one). Names in both keep their learned
        keys; new names get fresh keys (a warning says so); names left out are dropped. A saved name
        whose code cannot be found is fine as long as the new set leaves it out.
    :param env: passed to SB3's ``load``.
    :param allow_unbound: load even where some saved knowledge cannot be found (it raises when called):
        for what needs no knowledge, such as exporting the inner actor.
    :param kwargs: passed to SB3's ``load``: attributes that replace the saved ones (``learning_rate``, ...).
    """
    path = Path(path)
    data, params = _read_model_file(path)
    cls = algo_class(_saving_algo(path, algo, data), data)
    policy_kwargs = dict(data["policy_kwargs"])
    saved_names = _bind_saved_knowledge(policy_kwargs, data, params)
    saved_regulations = _bind_saved_regulations(policy_kwargs, path, allow_unbound)
    if saved_names is None and knowledge:
        raise ConfigError(
            f"'{path}' has no knowledge keys (its policy acts without knowledge: methods rl and rl+bc), so it "
            "cannot take knowledge at load: train with method 'kgrl'"
        )
    rebound = policy_kwargs if saved_names is not None or saved_regulations else None
    custom = _custom_objects(data, rebound, env)
    try:
        model = cls.load(path, env=env, device=device, custom_objects=custom, **kwargs)
    except (zipfile.BadZipFile, EOFError) as e:
        raise RunDirError(f"model file '{path}' is corrupt ({type(e).__name__}: {e}); retrain or restore it") from e
    if saved_names is not None:
        _restore_knowledge_set(model, path, saved_names, knowledge, allow_unbound)
    if saved_regulations and isinstance(model.policy, KnowledgeSetMixin):
        model.policy_kwargs = {**model.policy_kwargs, "regulations": model.policy.regulation_names}
    return model


def _custom_objects(data: dict[str, Any], policy_kwargs: dict[str, Any] | None, env: Any) -> dict[str, Any]:
    """What SB3's ``load`` is to take instead of the saved objects: the policy's kwargs with their knowledge
    and regulations bound (None: the saved ones), and a replay buffer it can build."""
    custom: dict[str, Any] = {} if policy_kwargs is None else {"policy_kwargs": policy_kwargs}
    if env is None and data.get("replay_buffer_class") is HerReplayBuffer:
        # SB3 builds a HerReplayBuffer only with an env (it needs compute_reward). Without one the
        # model can still predict and be evaluated: give it a plain dict buffer. Pass env= to go
        # on training with HER.
        custom.update(replay_buffer_class=DictReplayBuffer, replay_buffer_kwargs={})
    return custom


def _read_model_file(path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The data and parameters of an SB3 ``.zip``, read without building the model.

    :raises RunDirError: if the file is missing, corrupt or no SB3 model.
    """
    if not path.is_file():
        raise RunDirError(f"model file '{path}' does not exist; train one with `kgrl train` first")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data, params, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except (zipfile.BadZipFile, KeyError, ValueError, EOFError, RuntimeError) as e:
        raise RunDirError(f"model file '{path}' is corrupt ({type(e).__name__}: {e}); retrain or restore it") from e
    if not data or "policy_kwargs" not in data:
        raise RunDirError(
            f"model file '{path}' holds no SB3 model data (truncated, or not an SB3 model); retrain or restore it"
        )
    return data, params or {}


def _saving_algo(path: Path, algo: str | type[BaseAlgorithm] | None, data: dict[str, Any]) -> str | type[BaseAlgorithm]:
    """``algo``, or the algorithm that saved ``data`` where it is None.

    :raises ConfigError: where ``algo`` names another of SB3's algorithms than the one that saved it.
    """
    found = saved_algo(data)
    if algo is None:
        return found or "ppo"
    if isinstance(algo, str) and found is not None and algo != found and data.get("kgrl_algo") is None:
        raise ConfigError(
            f"model file '{path}' was saved by {found.upper()}, not {algo.upper()}; "
            f"load it with algo='{found}' (or leave algo out)"
        )
    return algo


def _bind_saved_knowledge(
    policy_kwargs: dict[str, Any], data: dict[str, Any], params: dict[str, Any]
) -> list[str] | None:
    """Replace the saved knowledge names in ``policy_kwargs`` by the knowledge of those names (unbound where
    it cannot be found), in the order of the policy's saved keys. Returns the set's own order of names, or
    None for a policy without knowledge."""
    saved_names = policy_kwargs.get("knowledge")
    if saved_names is None:
        return None
    saved_names = spec_names(saved_names)
    key_order = saved_names
    policy_class = data.get("policy_class")
    if isinstance(policy_class, type) and issubclass(policy_class, KnowledgeSetMixin):  # keyed by name
        key_order, saved_names = _names_with_keys(saved_names, params)
    policy_kwargs["knowledge"] = [_bind(n) for n in key_order]
    return saved_names


def _bind_saved_regulations(policy_kwargs: dict[str, Any], path: Path, allow_unbound: bool) -> bool:
    """Replace the saved regulation names in ``policy_kwargs`` by the regulations of those names. Returns
    whether there are any.

    :raises RegulationNotFoundError: where one cannot be found (unless ``allow_unbound``).
    """
    saved = policy_kwargs.get("regulations")
    if not saved:
        return False
    bound = [bind_regulation(r if isinstance(r, str) else r.name) for r in saved]
    missing = [r.name for r in bound if not r.bound]
    if missing and not allow_unbound:
        raise RegulationNotFoundError(
            f"model '{path}' uses regulation {', '.join(repr(n) for n in missing)} that cannot be found; import "
            "the module that registers it (@kgrl.regulation) before loading, or name it as 'module:function'"
        )
    policy_kwargs["regulations"] = bound
    return True


def _restore_knowledge_set(
    model: BaseAlgorithm,
    path: Path,
    saved_names: list[str],
    knowledge: Sequence[str | Knowledge] | None,
    allow_unbound: bool,
) -> None:
    """Put the loaded policy's knowledge back in the set's order, or give it the new set ``knowledge``;
    keep names, not code, in what a later ``model.save()`` pickles.

    :raises KnowledgeNotFoundError: where knowledge it keeps cannot be found (unless ``allow_unbound``).
    """
    policy = model.policy
    if isinstance(policy, KnowledgeSetMixin):
        position = {n: i for i, n in enumerate(saved_names)}
        policy.kgrl.knowledge = sorted(policy.kgrl.knowledge, key=lambda k: position[k.name])  # the set's order
    if knowledge is not None:
        policy.set_knowledge(knowledge)
    missing = [k.name for k in policy_knowledge(policy) if not k.bound]
    if missing and not allow_unbound:
        raise KnowledgeNotFoundError(
            f"model '{path}' uses knowledge {', '.join(missing)} that cannot be found; register or install "
            "it, or load with a knowledge set that leaves it out"
        )
    model.policy_kwargs = {**model.policy_kwargs, "knowledge": policy.knowledge_names}
