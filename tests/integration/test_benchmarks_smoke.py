"""The benchmarks' code runs (tiny sizes, no timing assertions: speed goals live in benchmarks/)."""

from __future__ import annotations

import argparse
import json

import torch as th

from benchmarks import knowledge_cost
from benchmarks.common import collect_observations, machine_info, print_table, write_result
from benchmarks.throughput import raw_env_fps


def test_knowledge_cost_functions_run_on_a_tiny_batch():
    obs = collect_observations("MiniGrid-DoorKey-8x8-v0", 8, n_envs=4)
    assert obs.shape == (8, 3, 7, 7) and obs.dtype == th.uint8
    head = knowledge_cost.make_head(knowledge_cost.copies(4))
    assert head.names == ["get_key_0", "open_door_1", "go_to_goal_2", "get_key_3"]
    fns = knowledge_cost.batch_variants(knowledge_cost.make_head(list(knowledge_cost.RULES)), obs)
    times = knowledge_cost.time_interleaved(fns, repeats=2, min_time=0.001)
    assert set(times) == {"get_key", "open_door", "go_to_goal", "3 rules", "attention+mixture", "KGRLHead.distribution"}
    assert all(t > 0 for t in times.values())


def test_rules_and_head_tables(capsys):
    obs = collect_observations("MiniGrid-DoorKey-8x8-v0", 8, n_envs=4)
    args = argparse.Namespace(repeats=1, min_time=0.001, n_knowledge=[1, 3], forward_batch=8)
    rows, scaling = knowledge_cost.rules_and_head({8: obs}, args)
    assert len(rows) == 6 and [r[0] for r in scaling] == [1, 3]
    print_table("t", ["a", "b"], [[1, 2.5]])
    assert "2.5" in capsys.readouterr().out


def test_raw_env_rate_and_result_file(tmp_path):
    assert raw_env_fps("MiniGrid-DoorKey-5x5-v0", frames=32, n_envs=4) > 0
    info = machine_info()
    assert {"date", "cpu", "torch", "stable_baselines3", "kgrl"} <= set(info)
    path = write_result("smoke", {"x": 1}, out_dir=tmp_path)
    data = json.loads(path.read_text())
    assert data["x"] == 1 and data["machine"]["kgrl"] == info["kgrl"]


def test_throughput_variants_and_target_ratios():
    from benchmarks import throughput

    assert throughput.raw_env_fps("MiniGrid-DoorKey-5x5-v0", frames=32, n_envs=4, vec_env="shm") > 0
    args = argparse.Namespace(env="MiniGrid-DoorKey-5x5-v0", n_envs=8, knowledge=None, paper_beta=True)
    ppo, kgrl = throughput.build_variant("ppo", args), throughput.build_variant("kgrl_fast", args)
    torchpool = throughput.build_variant("ppo_torchpool", args)
    try:
        assert type(ppo.env).__name__ == "DummyVecEnv"  # plain SB3 PPO as SB3 runs it
        assert kgrl.compile_rollouts and kgrl.train_threads == 2 and kgrl.policy.kgrl.beta == "one"
        pools = [type(m).__name__ for m in torchpool.policy.modules() if "Pool" in type(m).__name__]
        assert pools and set(pools) == {"MaxPool2d"}  # every one swapped (DoorKey-5x5's 7x7 view pools)
        assert any(type(m).__name__ == "MaxPool2x2" for m in ppo.policy.modules())
    finally:
        for m in (ppo, kgrl, torchpool):
            m.env.close()
    fps = {"raw": [1000.0, 1000.0], "ppo": [400.0, 500.0], "kgrl": [480.0, 450.0], "sac": [10.0], "sac_kgrl": [6.0]}
    med = {k: float(sum(v) / len(v)) for k, v in fps.items()}
    out = throughput.ratios(med, fps, authors_fps=200.0)
    assert out["kgrl_over_ppo"] == 465.0 / 450.0 and out["kgrl_over_ppo_paired"] == (1.2 + 0.9) / 2
    assert out["kgrl_over_raw_env"] == 0.465 and out["kgrl_over_authors"] == 465.0 / 200.0
    assert out["sac_kgrl_over_sac"] == 0.6 and "kgrl_fast_over_ppo" not in out  # only what was run
    # SAC at 10 steps/s is 100 ms a step; an inner step of 25 ms alone caps SAC-KGRL at 100 / 125 of it
    bound = throughput.ratios(med, fps, 200.0, {"inner_step_fresh_ms": 25.0})
    assert bound["sac_kgrl_bound_fresh"] == 0.8 and "sac_kgrl_bound_shared" not in bound


def test_inner_step_timing_draws_a_batch_only_when_fresh():
    from benchmarks import throughput
    from benchmarks.common import build

    model = build(
        "FetchReach-v4", "kgrl", n_envs=None, algo="sac", algo_kwargs={"learning_starts": 120, "batch_size": 8}
    )
    try:
        model.learn(150)
        buffer, draws = model.replay_buffer, []
        sample = buffer.sample
        buffer.sample = lambda *a, **k: draws.append(1) or sample(*a, **k)
        assert throughput.inner_step_seconds(model, 3) > 0 and len(draws) == 3
        assert throughput.inner_step_seconds(model, 3, shared=True) > 0 and len(draws) == 4  # one, beforehand
    finally:
        model.env.close()


def test_median_frames_counts_unreached_seeds_past_the_cap():
    from benchmarks.sample_efficiency import _median_frames

    runs = [{"frames_to_threshold": f} for f in (401_408, None, 870_400)]
    assert _median_frames(runs, 1_000_000) == 870_400
    assert _median_frames(runs[1:], 1_000_000) == "> 1000000"
    assert _median_frames(runs[:1], 1_000_000) == 401_408


def test_fetch_reach_benchmark_records_curves_and_merges(tmp_path, capsys):
    import pytest

    pytest.importorskip("gymnasium_robotics")
    from benchmarks import fetch_reach

    first, second, merged = tmp_path / "kgrl.json", tmp_path / "rl.json", tmp_path / "both.json"
    tiny = ["--steps", "60", "--episodes", "2", "--curve-every", "30", "--curve-episodes", "2"]
    assert fetch_reach.main([*tiny, "--methods", "kgrl", "--out", str(first)]) == 0
    assert fetch_reach.main([*tiny, "--methods", "rl", "--out", str(second)]) == 0
    run = json.loads(first.read_text())["runs"][0]
    assert run["method"] == "sac-kgrl" and run["inner_sac"]  # the preset's default
    assert [p["steps"] for p in run["curve"]] == [30, 60]
    assert {"success", "inner_success", "inner_weight"} <= set(run["curve"][0])
    assert "inner_success" not in json.loads(second.read_text())["runs"][0]["curve"][0]
    assert fetch_reach.main(["--merge", str(first), str(second), "--out", str(merged)]) == 0
    data = json.loads(merged.read_text())
    assert set(data["summary"]) == {"sac-kgrl", "sac-rl"} and merged.with_suffix(".png").is_file()
    with pytest.raises(SystemExit):  # the same run twice
        fetch_reach.main(["--merge", str(first), str(first), "--out", str(merged)])
    assert "more than once" in capsys.readouterr().err


def test_every_benchmark_module_imports():
    import importlib
    import pkgutil

    import benchmarks

    names = [m.name for m in pkgutil.iter_modules(benchmarks.__path__) if m.name != "__main__"]
    assert {"throughput", "sac_attention", "baselines", "fetch_reach"} <= set(names)
    for name in names:
        importlib.import_module(f"benchmarks.{name}")  # an import error (a moved helper) fails here, by name
