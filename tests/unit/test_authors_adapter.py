"""kgrl's adapter for the authors' code (benchmarks/authors_adapter.py) and the comparison's arithmetic
(benchmarks/authors_code.py), with fake envs and stand-in files: no checkout of the authors' code needed."""

from __future__ import annotations

import importlib.util
import json
import sys
import types
from pathlib import Path
from types import SimpleNamespace

import gymnasium
import numpy as np
import pytest
import torch

from benchmarks import authors_adapter as adapter
from benchmarks import authors_code

IMAGE = gymnasium.spaces.Box(0, 255, (7, 7, 3), dtype=np.uint8)


class FakeMiniGrid:
    """A Gymnasium env with MiniGrid's dict observation, recording the seeds its resets get."""

    def __init__(self, ends: tuple[bool, bool] = (False, False)):
        text = gymnasium.spaces.Text(20)
        self.observation_space = gymnasium.spaces.Dict(
            {"image": IMAGE, "direction": gymnasium.spaces.Discrete(4), "mission": text}
        )
        self.action_space = gymnasium.spaces.Discrete(7)
        self.ends = ends
        self.reset_seeds: list[int | None] = []
        self.closed = False

    def obs(self) -> dict:
        return {"image": np.zeros((7, 7, 3), np.uint8), "direction": 0, "mission": "get the key"}

    def reset(self, seed: int | None = None) -> tuple[dict, dict]:
        self.reset_seeds.append(seed)
        return self.obs(), {"reset": True}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        return self.obs(), 0.5, self.ends[0], self.ends[1], {"action": action}

    def close(self) -> None:
        self.closed = True


def test_old_api_reset_returns_the_observation_and_seed_seeds_the_next_reset_only():
    env = adapter.OldGymEnv(FakeMiniGrid())
    assert env.seed(7) == [7]
    obs = env.reset()
    assert isinstance(obs, dict) and set(obs) == {"image", "direction", "mission"}  # no (obs, info) pair
    env.reset()
    assert env.env.reset_seeds == [7, None]  # later resets continue the stream, as gym 0.21's did
    env.close()
    assert env.env.closed


@pytest.mark.parametrize(("terminated", "truncated"), [(False, False), (True, False), (False, True), (True, True)])
def test_old_api_step_is_the_4_tuple_with_done_either_end(terminated, truncated):
    env = adapter.OldGymEnv(FakeMiniGrid(ends=(terminated, truncated)))
    env.reset()
    out = env.step(3)
    assert len(out) == 4
    obs, reward, done, info = out
    assert obs["mission"] == "get the key" and reward == 0.5 and info == {"action": 3}
    assert done is (terminated or truncated)


def test_old_api_observation_space_has_only_the_image():
    env = adapter.OldGymEnv(FakeMiniGrid())
    assert isinstance(env.observation_space, gymnasium.spaces.Dict)
    assert list(env.observation_space.spaces) == ["image"]  # what their preprocessor checks for
    assert env.observation_space["image"] == IMAGE and env.action_space == gymnasium.spaces.Discrete(7)


@pytest.fixture
def clean_modules():
    """Put back what the aliases replace in sys.modules, so that no other test sees them."""
    names = ("gym", "gym_minigrid", "tensorboardX")
    saved = {n: sys.modules.get(n) for n in names}
    for n in names:
        sys.modules.pop(n, None)
    yield
    for n, module in saved.items():
        if module is None:
            sys.modules.pop(n, None)
        else:
            sys.modules[n] = module


def test_aliases_map_gym_and_gym_minigrid_for_their_imports(clean_modules):
    installed = adapter.install_aliases()
    assert {"gym", "gym_minigrid"} <= set(installed)
    import gym  # type: ignore[import-not-found]  # the adapter's module, as their code imports it
    import gym_minigrid  # type: ignore[import-not-found]
    import minigrid

    assert gym_minigrid is minigrid
    assert gym.Env is gymnasium.Env and gym.spaces is gymnasium.spaces  # their ParallelEnv(gym.Env), spaces checks
    env = gym.make("MiniGrid-Empty-5x5-v0")
    assert isinstance(env, adapter.OldGymEnv) and list(env.observation_space.spaces) == ["image"]
    env.seed(3)
    first = env.reset()
    assert first["image"].shape == (7, 7, 3) and "mission" in first  # their preprocessor reads both
    obs, reward, done, _ = env.step(2)
    assert reward == 0.0  # Empty-5x5: one step forward does not reach the goal
    assert isinstance(done, bool) and obs["image"].shape == (7, 7, 3)
    again = gym.make("MiniGrid-Empty-5x5-v0")
    again.seed(3)
    assert np.array_equal(again.reset()["image"], first["image"])  # seed() seeds the reset
    env.close()
    again.close()
    assert adapter.install_aliases()[:2] == ["gym", "gym_minigrid"]  # again: the same module stays


def test_aliases_refuse_a_process_that_imported_another_gym(clean_modules):
    sys.modules["gym"] = types.ModuleType("gym")
    with pytest.raises(adapter.AuthorsCodeError, match="real `gym`"):
        adapter.install_aliases()


def test_kgrls_observations_reach_their_model_as_minigrids_own_image():
    from kgrl.envs import EnvSpec, make_env

    env = make_env(EnvSpec("MiniGrid-DoorKey-5x5-v0"), n_envs=1, seed=5)
    raw = gymnasium.make("MiniGrid-DoorKey-5x5-v0")
    try:
        ours = [adapter.their_image(env.reset())[0]]
        theirs = [raw.reset(seed=5)[0]["image"]]  # what their code reads, through OldGymEnv
        for _ in range(3):  # and after steps (turning right)
            ours.append(adapter.their_image(env.step(np.array([1]))[0])[0])
            theirs.append(raw.step(1)[0]["image"])
    finally:
        env.close()
        raw.close()
    assert ours[0].dtype == torch.float and ours[0].shape == (7, 7, 3)
    assert all(torch.equal(a, torch.as_tensor(b, dtype=torch.float)) for a, b in zip(ours, theirs))


STAND_IN = """import torch


def get_expert_actions(obs, expert_rules, env_name=""):
    expert_actions = torch.zeros((obs.image.shape[0], len(expert_rules), 7), device='cuda:0')
    return expert_actions
"""


def stand_in_checkout(root: Path, knowledge: str = STAND_IN) -> Path:
    """A folder laid out as the authors' repository, with a stand-in for their rules' function."""
    folder = root / adapter.FOLDER
    for name in adapter.REQUIRED:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text("")
    (folder / adapter.DEVICE_FILE).write_text(knowledge)
    return root


def load_copy(path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location("stand_in_knowledge", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_device_fix_puts_the_rules_output_on_the_observations_device(tmp_path):
    checkout = stand_in_checkout(tmp_path / "KGRL")
    original = checkout / adapter.FOLDER / adapter.DEVICE_FILE
    copy = adapter.patched_copy(checkout, tmp_path / "copy")
    assert original.read_text() == STAND_IN  # their checkout is only read
    fixed = (copy / adapter.DEVICE_FILE).read_text()
    assert fixed == STAND_IN.replace("device='cuda:0'", "device=obs.image.device")  # that, and nothing else
    rules = load_copy(copy / adapter.DEVICE_FILE).get_expert_actions
    for device in ("cpu", "meta"):  # "meta": a device that is not the CPU, on any machine
        out = rules(SimpleNamespace(image=torch.zeros(4, 7, 7, 3, device=device)), ["get the key", "open the door"])
        assert out.shape == (4, 2, 7) and out.device.type == device


@pytest.mark.parametrize("times", [0, 2])
def test_device_fix_refuses_code_it_does_not_know(tmp_path, times):
    body = "import torch\n" + "x = torch.zeros(1, device='cuda:0')\n" * times
    checkout = stand_in_checkout(tmp_path / "KGRL", knowledge=body)
    with pytest.raises(adapter.AuthorsCodeError, match=f"{times} times, not once"):
        adapter.patched_copy(checkout, tmp_path / "copy")


def test_a_folder_that_is_not_their_checkout_is_named(tmp_path):
    with pytest.raises(adapter.AuthorsCodeError, match=r"not a checkout of the authors' code .*git clone"):
        adapter.find_folder(tmp_path)
    assert adapter.find_folder(stand_in_checkout(tmp_path / "KGRL")) == tmp_path / "KGRL" / adapter.FOLDER
    # The minigrid-kgrl folder itself is accepted too.
    assert adapter.find_folder(tmp_path / "KGRL" / adapter.FOLDER) == tmp_path / "KGRL" / adapter.FOLDER


def test_the_copy_leaves_out_links(tmp_path):
    checkout = stand_in_checkout(tmp_path / "KGRL")
    secret = tmp_path / "secret.py"
    secret.write_text("SECRET = 1\n")
    (checkout / adapter.FOLDER / "utils" / "linked.py").symlink_to(secret)
    copy = adapter.patched_copy(checkout, tmp_path / "copy")
    assert (copy / "utils" / "__init__.py").is_file() and not (copy / "utils" / "linked.py").exists()


def test_train_defaults_are_read_from_the_source_without_running_it(tmp_path):
    script = tmp_path / "train.py"
    script.write_text(
        "import argparse\nparser = argparse.ArgumentParser()\n"
        'parser.add_argument("--lr", type=float, default=0.001)\n'
        'parser.add_argument("--frames-per-proc", type=int, default=None)\n'
        'parser.add_argument("--frames", type=int, default=10**7)\n'
        'parser.add_argument("--text", action="store_true", default=False)\n'
        "raise SystemExit('run')\n"
    )
    assert adapter.train_defaults(script) == {"lr": 0.001, "frames_per_proc": None, "text": False}


def test_recording_algo_saves_the_weights_after_the_updates_it_keeps(tmp_path):
    class Algo:  # torch-ac's PPOAlgo's two methods that the recorder wraps
        def __init__(self, model):
            self.acmodel = model

        def update_parameters(self, exps):
            with torch.no_grad():
                self.acmodel.weight += 1
            return {"loss": exps}

    model = torch.nn.Linear(2, 1, bias=False)
    torch.nn.init.constant_(model.weight, 0.25)  # sums of it are exact in float32
    recording = adapter.recording_algo(Algo, tmp_path, keep={0, 2})
    algo = recording(model)
    start = algo.acmodel.weight.detach().clone()
    assert [algo.update_parameters(i) for i in range(3)] == [{"loss": 0}, {"loss": 1}, {"loss": 2}]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model_u0.pt", "model_u2.pt"]
    for n in (0, 2):
        saved = torch.load(tmp_path / adapter.snapshot_name(n), weights_only=True)["weight"]
        assert torch.equal(saved, start + n)


def test_curve_points_follow_kgrls_evaluation_schedule():
    # Every 3,000 frames in steps of 16 envs: the first step past each multiple, scored with the weights of the
    # rollout it falls in (2,048 frames an update); the end with every update.
    assert authors_code.curve_points(8192, 3000, 16, 2048) == [(0, 0), (3008, 1), (6000, 2), (8192, 4)]
    # The last step on a multiple: no second point at the end; it scores the weights before the last update.
    assert authors_code.curve_points(4096, 2048, 16, 2048) == [(0, 0), (2048, 0), (4096, 1)]


def test_frames_to_threshold_and_overlap():
    curve = [{"frames": 0, "mean_return": 0.0}, {"frames": 10, "mean_return": 0.95}, {"frames": 20, "mean_return": 0.5}]
    assert authors_code.frames_to(curve, 0.9) == 10 and authors_code.frames_to(curve, 0.96) is None
    assert authors_code.overlap([0.1, 0.5], [0.5, 0.9]) and not authors_code.overlap([0.1, 0.4], [0.5, 0.9])
    assert not authors_code.overlap([], [0.5])


def kgrl_run(path: Path, seed: int, curve: list[tuple[int, float]], final: float) -> None:
    """A finished kgrl run directory as `kgrl train` leaves one (config, curve, final evaluation, train.json)."""
    from kgrl.experiments.config import resolve_config
    from kgrl.experiments.run_dir import RunDir

    run = RunDir(path)
    overrides = {"seed": seed, "timesteps": 4096, "eval_every": 2048, "eval_curve_episodes": 2, "eval_episodes": 4}
    cfg = resolve_config("MiniGrid-DoorKey-5x5-v0", "ppo", overrides=overrides)
    run.start(cfg)
    run.evaluations.write_text("".join(json.dumps({"frames": f, "mean_return": r}) + "\n" for f, r in curve))
    run.write_eval({"mean_return": final}, "eval")
    run.model.write_bytes(b"")
    run.finish({"timesteps": 4096})


def authors_record(out: Path, seed: int, curve: list[tuple[int, float]], final: float) -> None:
    where = authors_code.seed_dir(out, "MiniGrid-DoorKey-5x5-v0", seed)
    where.mkdir(parents=True)
    settings = {"env": "MiniGrid-DoorKey-5x5-v0", "seed": seed, "model": "kian", "frames": 4096}
    settings |= {"eval_every": 2048, "eval_curve_episodes": 2, "eval_episodes": 4, "deterministic": False}
    settings |= {"threshold": 0.9}
    data = {"settings": settings, "frames_trained": 4096, "final": {"mean_return": final}}
    data |= {"curve": [{"frames": f, "mean_return": r} for f, r in curve], "machine": {"date": "d", "cpu": "c"}}
    (where / authors_code.RECORD).write_text(json.dumps(data))


def test_report_reads_both_sides_per_seed_and_says_whether_they_overlap(tmp_path, capsys):
    authors, kgrl = tmp_path / "authors", tmp_path / "kgrl"
    authors_record(authors, 0, [(0, 0.0), (2048, 0.91), (4096, 0.95)], 0.93)
    authors_record(authors, 1, [(0, 0.0), (2048, 0.2), (4096, 0.5)], 0.40)
    kgrl_run(kgrl / "s0", 0, [(0, 0.0), (2048, 0.5), (4096, 0.92)], 0.96)
    kgrl_run(kgrl / "s1", 1, [(0, 0.0), (2048, 0.95), (4096, 0.97)], 0.97)
    (kgrl / "s2").mkdir()  # started, nothing written: not a run directory, left out
    broken = authors_code.seed_dir(authors, "MiniGrid-DoorKey-5x5-v0", 2)
    broken.mkdir(parents=True)
    (broken / authors_code.RECORD).write_text('{"settings": 3}')  # not a record of learn's: left out, said so
    out = tmp_path / "cmp.md"
    assert authors_code.main(["report", "--authors", str(authors), "--kgrl", str(kgrl), "--out", str(out)]) == 0
    assert "s2/record.json' is not a record of `learn`" in capsys.readouterr().err
    env = json.loads(out.with_suffix(".json").read_text())["envs"]["MiniGrid-DoorKey-5x5-v0"]
    theirs, ours = env["sides"]["the authors' code (kian)"], env["sides"]["kgrl (--profile kgrl)"]
    assert theirs["frames_to_threshold"] == [2048, None] and theirs["final"] == [0.93, 0.40]
    assert ours["frames_to_threshold"] == [4096, 2048] and ours["final"] == [0.96, 0.97]
    assert theirs["reached"] == "1/2" and theirs["median_frames_to_threshold"] == 2048  # of those that reached it
    assert not env["final_overlap"] and env["frames_overlap"] and env["same_protocol"]
    text = out.read_text()
    assert "| the authors' code (kian) | 2 | 2,048, never | 2,048 (1/2) | 0.93, 0.40 | 0.67 |" in text
    assert "Final returns: the ranges do not overlap. Frames to 0.9: the ranges overlap." in text
