"""The Knowledge API: validation, registry, module:function loading, combine."""

from __future__ import annotations

import ast
import pickle
import sys
import textwrap
from pathlib import Path

import pytest
import torch as th

import kgrl
from kgrl.errors import KnowledgeNotFoundError, KnowledgeOutputError, KnowledgeSpaceError
from kgrl.knowledge import (
    GaussianOutput,
    Knowledge,
    MaskOutput,
    ProbsOutput,
    combine,
    get_knowledge,
    resolve,
    unbound,
)

OBS = th.zeros(4, 3)


def returning(value, kind="probs", name="bad") -> Knowledge:
    return Knowledge(name, lambda obs: value, kind=kind)


@pytest.mark.parametrize(
    ("value", "kind", "message"),
    [
        (th.full((4, 3), float("nan")), "probs", "non-finite"),
        (th.tensor([[0.5, 0.5, float("inf")]] * 4), "probs", "non-finite"),
        (th.ones(4, 2) / 2, "probs", r"shape \(4, 2\)"),
        (th.ones(3, 3) / 3, "probs", r"shape \(3, 3\)"),
        (th.tensor([[1.5, -0.5, 0.0]] * 4), "probs", "negative probability"),
        (th.tensor([[0.5, 0.2, 0.0]] * 4), "probs", "summing to 0.7"),
        (th.ones(4, 3, dtype=th.long), "probs", "dtype"),
        (th.tensor([[0.0, 2.0, 1.0]] * 4), "mask", "mask value 2"),
        (th.full((4, 3), float("nan")), "mask", "mask value nan"),
        ([[1, 0, 0]] * 4, "mask", "type list"),
        (th.zeros(4, 3), "gaussian", "mean, log_std"),
        ((th.zeros(4, 3), th.full((4, 3), float("nan"))), "gaussian", "non-finite log_std"),
        ((th.zeros(4, 2), th.zeros(4, 3)), "gaussian", r"mean of shape \(4, 2\)"),
    ],
)
def test_invalid_outputs_raise_an_error_naming_the_knowledge(value, kind, message):
    k = returning(value, kind)
    with pytest.raises(KnowledgeOutputError, match=rf"knowledge 'bad' returned .*{message}"):
        k(OBS, 3)


def test_valid_outputs_pass_and_masks_become_float():
    probs = returning(th.ones(4, 3) / 3)(OBS, 3)
    assert isinstance(probs, ProbsOutput) and probs.values.shape == (4, 3)
    mask = returning(th.tensor([[True, False, False]] * 4), "mask")(OBS, 3)
    assert isinstance(mask, MaskOutput) and mask.values.dtype == th.float32 and mask.values[0].tolist() == [1, 0, 0]
    gaussian = returning((th.zeros(4, 3), th.tensor(-1.0)), "gaussian")(OBS, 3)
    assert isinstance(gaussian, GaussianOutput) and gaussian.log_std.shape == () and gaussian.speaks is None


def test_action_space_checks():
    k = get_knowledge("get_key")
    k.check_action_space(n_actions=7)
    with pytest.raises(KnowledgeSpaceError, match="speaks for 7 actions but the environment has 3"):
        k.check_action_space(n_actions=3)
    with pytest.raises(KnowledgeSpaceError, match="discrete"):
        k.check_action_space(action_dim=4)
    with pytest.raises(KnowledgeSpaceError, match="continuous"):
        get_knowledge("move_to_goal").check_action_space(n_actions=7)


def test_registry_and_decorator():
    @kgrl.knowledge("test_always_first", kind="mask", n_actions=3)
    def always_first(obs):
        """Always suggest action 0."""
        out = th.zeros(obs.shape[0], 3)
        out[:, 0] = 1
        return out

    assert get_knowledge("test_always_first") is always_first
    assert always_first.description == "Always suggest action 0."
    assert "test_always_first" in [k.name for k in kgrl.list_knowledge()]
    with pytest.raises(ValueError, match="already registered"):
        kgrl.register(Knowledge("test_always_first", lambda o: o))


def test_the_registration_of_the_test_before_is_gone():
    # conftest's _restore_registries undid test_registry_and_decorator's registration (this runs after it).
    assert "test_always_first" not in [k.name for k in kgrl.list_knowledge()]
    with pytest.raises(KnowledgeNotFoundError):
        get_knowledge("test_always_first")


def test_unknown_names_say_what_exists():
    with pytest.raises(KnowledgeNotFoundError, match=r"unknown knowledge .nope.; registered: .*get_key"):
        get_knowledge("nope")
    with pytest.raises(KnowledgeNotFoundError, match="cannot import module 'no_such_module_xyz'"):
        get_knowledge("no_such_module_xyz:f")
    with pytest.raises(KnowledgeNotFoundError, match="has no attribute 'nope'"):
        get_knowledge("kgrl.knowledge.minigrid:nope")
    with pytest.raises(KnowledgeSpaceError, match="given twice"):
        resolve(["get_key", "get_key"])


def test_module_function_loading(tmp_path, monkeypatch):
    (tmp_path / "user_rules_mod.py").write_text(
        textwrap.dedent(
            """
            import torch
            import kgrl

            def plain(obs):
                return torch.full((obs.shape[0], 2), 0.5)

            def masky(obs):
                return torch.ones(obs.shape[0], 2)
            masky.kgrl_kind = "mask"

            decorated = kgrl.knowledge("ignored_name", kind="mask", registered=False)(masky)
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    plain = get_knowledge("user_rules_mod:plain")
    assert plain.name == "user_rules_mod:plain" and plain.kind == "probs"
    assert get_knowledge("user_rules_mod:masky").kind == "mask"
    decorated = get_knowledge("user_rules_mod:decorated")
    assert decorated.name == "user_rules_mod:decorated" and decorated.kind == "mask"
    # Pickling stores the name only; unpickling imports the code again.
    restored = pickle.loads(pickle.dumps(plain))
    assert restored.name == plain.name and restored.fn is plain.fn
    sys.modules.pop("user_rules_mod", None)


def test_unbound_knowledge_raises_when_called():
    k = unbound("gone:rule", "module gone not found")
    with pytest.raises(KnowledgeNotFoundError, match="'gone:rule' of this model is not available"):
        k(OBS)


def test_combine_first_and_union():
    a = returning(th.tensor([[1.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]), "mask", "ka")
    b = returning(th.tensor([[0.0, 1, 0], [0, 1, 1], [0, 0, 0], [0, 0, 1]]), "mask", "kb")
    first = combine(a, b)(OBS, 3).values
    assert first.tolist() == [[1, 0, 0], [0, 1, 1], [0, 0, 0], [0, 0, 1]]
    union = combine(a, b, mode="union", name="ab")
    assert union.name == "ab"
    assert union(OBS, 3).values.tolist() == [[1, 1, 0], [0, 1, 1], [0, 0, 0], [0, 0, 1]]
    p = returning(th.tensor([[0.2, 0.3, 0.5]] * 4), "probs", "kp")
    mixed = combine(a, p)(OBS, 3).values  # masks become probabilities; first suggestion wins
    assert th.allclose(mixed[0], th.tensor([1.0, 0, 0])) and th.allclose(mixed[1], th.tensor([0.2, 0.3, 0.5]))
    with pytest.raises(ValueError, match="masks only"):
        combine(a, p, mode="union")
    assert combine("get_key", "open_door", "go_to_goal").name == "get_key+open_door+go_to_goal"


def test_combined_knowledge_is_registered_and_its_default_name_resolves():
    a = returning(th.tensor([[1.0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]), "mask", "ka")
    b = returning(th.tensor([[0.0, 1, 0], [0, 1, 1], [0, 0, 0], [0, 0, 1]]), "mask", "kb")
    union = combine(a, b, mode="union", name="test_a_or_b")
    assert get_knowledge("test_a_or_b") is union  # registered: a saved policy re-binds it by name
    assert combine(a, b, mode="union", name="test_a_or_b") is union  # the same combination again
    with pytest.raises(ValueError, match="registered as something else"):
        combine(a, b, name="test_a_or_b")  # another mode under the same name
    # Default names resolve from the parts' names alone (as in a fresh process): "+" first, "|" union.
    rules = ("get_key", "open_door", "go_to_goal")
    obs = th.zeros(2, 3, 7, 7)
    obs[0, 0, 3, 4] = 5  # a key right in front of the agent in the first state
    obs[1, 0, 5, 2] = 8  # a goal ahead and to the right in the second
    assert "get_key+open_door+go_to_goal" not in [k.name for k in kgrl.list_knowledge()]  # not registered
    parsed = get_knowledge("get_key+open_door+go_to_goal")
    assert parsed.name == "get_key+open_door+go_to_goal" and parsed.kind == "mask"
    assert th.equal(parsed(obs, 7).values, combine(*rules)(obs, 7).values)
    either = get_knowledge("get_key|go_to_goal")
    expected = th.maximum(get_knowledge("get_key")(obs, 7).values, get_knowledge("go_to_goal")(obs, 7).values)
    assert th.equal(either(obs, 7).values, expected)
    with pytest.raises(KnowledgeNotFoundError, match=r"combination of get_key, nope, but unknown knowledge 'nope'"):
        get_knowledge("get_key+nope")


def test_a_group_runs_once_per_batch_for_all_its_members():
    from kgrl.knowledge.base import evaluate_knowledge

    calls = []

    def pole_rules(obs):  # the README's example
        calls.append(obs)
        right = obs[:, 2:3] > 0
        towards = th.cat([~right, right], dim=1)
        return th.stack([towards, ~towards])

    towards, away = kgrl.knowledge_group(
        "pole_rules", pole_rules, ["towards_pole", "away_from_pole"], kind="mask", n_actions=2
    )
    assert get_knowledge("towards_pole") is towards and towards.group is away.group
    obs = th.tensor([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.2, 0.0]])
    outs = evaluate_knowledge([away, towards], obs, 2)
    assert len(calls) == 1  # one call for both members
    assert outs[1].values.tolist() == [[0.0, 1.0], [1.0, 0.0]] and outs[0].values.tolist() == [[1.0, 0.0], [0.0, 1.0]]
    assert th.equal(towards(obs, 2).values, outs[1].values) and len(calls) == 2  # alone, a member runs the group itself
    # Nothing is kept between calls: a changed batch gets fresh outputs.
    obs[0, 2] = -1.0
    assert evaluate_knowledge([towards], obs, 2)[0].values.tolist() == [[1.0, 0.0], [1.0, 0.0]]
    # Each member's output is validated as any knowledge's, and a group must give one per member.
    bad, _ = kgrl.knowledge_group("bad_group", lambda o: th.full((2, o.shape[0], 2), 0.5), ["b1", "b2"], kind="mask")
    with pytest.raises(KnowledgeOutputError, match=r"knowledge 'b1' returned a mask value 0\.5"):
        bad(obs, 2)
    short, _ = kgrl.knowledge_group("short_group", lambda o: [th.ones(o.shape[0], 2)], ["s1", "s2"], kind="mask")
    with pytest.raises(KnowledgeOutputError, match=r"group 'short_group' returned 1 outputs for its 2 members"):
        short(obs, 2)


def test_nested_combinations_keep_their_meaning_by_name():
    def rows(row):
        return lambda obs: th.tensor([row] * obs.shape[0])

    for name, row in (("test_na", [1.0, 0, 0]), ("test_nb", [0.0, 0, 0]), ("test_nc", [0.0, 1, 0])):
        kgrl.register(Knowledge(name, rows(row), kind="mask", n_actions=3))
    nested = combine(combine("test_na", "test_nb", mode="union"), "test_nc")
    assert nested.name == "(test_na|test_nb)+test_nc"  # bracketed: not union(a, first(b, c))
    from kgrl.knowledge import registry

    registry.unregister(nested.name)
    registry.unregister("test_na|test_nb")
    again = get_knowledge(nested.name)  # as a fresh process would build it from the name
    assert th.equal(again(OBS, 3).values, nested(OBS, 3).values) and again(OBS, 3).values[0].tolist() == [1.0, 0, 0]
    assert combine("test_na", "test_nc") is combine("test_na", "test_nc")  # recipes compare by names
    with pytest.raises(KnowledgeNotFoundError, match=r"mixes '\+' and '\|' at one level"):
        get_knowledge("test_na|test_nb+test_nc")


def test_registry_isolated_undoes_what_the_block_registers_or_replaces():
    from kgrl.knowledge import registry

    rule = registry.get("get_key")
    with registry.isolated():
        kgrl.register(Knowledge("test_iso", lambda obs: obs))
        kgrl.register(Knowledge("get_key", lambda obs: obs), overwrite=True)
        assert "test_iso" in registry.registered_names() and registry.get("get_key") is not rule
    assert registry.get("test_iso") is None and registry.get("get_key") is rule
    with pytest.raises(KnowledgeNotFoundError, match="knowledge 'test_iso' is not registered"):
        registry.unregister("test_iso")


def test_space_descriptions():
    import gymnasium as gym
    import numpy as np

    from kgrl.knowledge.base import space_layout, space_shapes

    image = gym.spaces.Box(0, 255, (3, 7, 7), np.uint8)
    fetch = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (10,)), "desired_goal": gym.spaces.Box(-1, 1, (3,))})
    assert space_layout(image) == "Box(3, 7, 7) uint8" and space_shapes(image) == (3, 7, 7)
    assert space_layout(gym.spaces.Discrete(7)) == "Discrete(7,) int64" and space_shapes(gym.spaces.Discrete(7)) == ()
    assert space_layout(fetch) == {"observation": "Box(10,) float32", "desired_goal": "Box(3,) float32"}
    assert space_shapes(fetch) == {"observation": (10,), "desired_goal": (3,)}


def _imports(tree: ast.AST) -> list[str]:
    """Every module an AST imports, at any depth (a function's imports too); ``from P import m`` names
    ``P.m`` where ``m`` is a module of the package."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            subs = [f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in KNOWLEDGE_MODULES]
            out += subs or [node.module]
    return out


KNOWLEDGE_DIR = Path(kgrl.__file__).parent / "knowledge"
KNOWLEDGE_MODULES = {
    "kgrl.knowledge" + ("" if p.stem == "__init__" else f".{p.stem}"): p for p in KNOWLEDGE_DIR.glob("*.py")
}


def test_knowledge_modules_import_no_cycle_and_nothing_above_them():
    graph = {
        m: [i for i in _imports(ast.parse(p.read_text())) if i.startswith("kgrl.")]
        for m, p in KNOWLEDGE_MODULES.items()
    }
    # Below the knowledge: the errors and the version, and the networks-as-data module that reads a .kgrl
    # file's layers (torch layers only; tests/unit/test_layers.py keeps it free of cycles).
    below = {"kgrl.errors", "kgrl.version", "kgrl.nn.as_data"}
    above = {m: [i for i in deps if i not in KNOWLEDGE_MODULES and i not in below] for m, deps in graph.items()}
    assert not any(above.values()), f"knowledge imports modules above it: {above}"

    def cycle_from(m: str, path: list[str]) -> list[str] | None:
        if m in path:
            return [*path[path.index(m) :], m]
        for dep in graph.get(m, []):
            found = cycle_from(dep, [*path, m])
            if found:
                return found
        return None

    cycles = [c for m in graph if (c := cycle_from(m, []))]
    assert not cycles, f"import cycles in kgrl.knowledge: {cycles[0]}"
    assert graph["kgrl.knowledge.base"] == ["kgrl.errors"]  # the type and its validation depend on nothing else


def test_the_pendulum_controller_swings_up_and_holds_and_names_a_wrong_observation():
    import gymnasium as gym
    import numpy as np

    k = get_knowledge("pendulum_swing_up")
    env = gym.make_vec("Pendulum-v1", num_envs=4)
    obs, _ = env.reset(seed=0)
    total = np.zeros(4)
    for _ in range(200):
        out = k(th.as_tensor(obs))
        mean, log_std = out.mean, out.log_std
        obs, reward, *_ = env.step(mean.numpy())
        total += reward
    env.close()
    # Upright at the end of every episode (cos theta near 1), which random torques never reach.
    assert np.all(obs[:, 0] > 0.99), obs
    assert float(log_std.max()) == -1.0
    with pytest.raises(KnowledgeOutputError, match="Pendulum-v1"):
        k(th.zeros(2, 4))


def test_the_lunar_lander_controller_lands_and_names_a_wrong_observation():
    import gymnasium as gym
    import numpy as np

    k = get_knowledge("lunar_lander_land")
    env = gym.make_vec("LunarLanderContinuous-v3", num_envs=4, vectorization_mode="sync")
    obs, _ = env.reset(seed=0)
    total, done = np.zeros(4), np.zeros(4, dtype=bool)
    while not done.all():
        out = k(th.as_tensor(obs))
        mean, log_std = out.mean, out.log_std
        obs, reward, terminated, truncated, _ = env.step(mean.numpy())
        total += np.where(done, 0.0, reward)
        done |= terminated | truncated
    env.close()
    # Gymnasium counts 200 as solved; random actions score about -200, a crash -100 at the end alone.
    assert np.all(total > 200), total
    assert float(log_std.max()) == -1.0
    with pytest.raises(KnowledgeOutputError, match="LunarLanderContinuous-v3"):
        k(th.zeros(2, 3))
