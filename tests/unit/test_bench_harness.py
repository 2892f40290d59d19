"""The benchmarks' harness (benchmarks/harness.py): names, cells skipped once finished, what a result records,
the default report. No benchmark runs here: tests/integration/test_benchmarks_smoke.py runs them."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from benchmarks import harness


def test_names_accept_the_older_spellings_and_refuse_an_unknown_one():
    assert harness.canonical("sample-efficiency") == "sample_efficiency"
    assert harness.canonical("knowledge") == "knowledge_cost"  # `python -m benchmarks knowledge` before
    with pytest.raises(SystemExit, match=r"unknown benchmark 'thruput'.*throughput"):
        harness.canonical("thruput")


def test_every_listed_benchmark_is_a_module_with_a_line(capsys):
    assert harness.main([]) == 0
    out = capsys.readouterr().out
    for name in harness.BENCHMARKS:
        assert (harness.HERE / f"{name}.py").is_file()
        assert f"  {name.ljust(max(map(len, harness.BENCHMARKS)))}  {harness.summary(name)}" in out
        assert harness.summary(name)


def test_cells_are_made_once_and_each_result_records_its_command_and_machine(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(harness, "_command", ["demo", "run", "--out", str(tmp_path)])
    made: list[str] = []

    def cell(name: str) -> harness.Cell:
        return harness.Cell(name, tmp_path / f"{name}.json", lambda: made.append(name) or {"value": len(made)})

    (tmp_path / "b.json").write_text('{"value": -1}')  # finished before this run
    assert harness.run_cells([cell("a"), cell("b"), cell("c")]) == (2, 1)
    assert made == ["a", "c"]
    a = json.loads((tmp_path / "a.json").read_text())
    c = json.loads((tmp_path / "c.json").read_text())
    assert (a["value"], c["value"]) == (1, 2) and json.loads((tmp_path / "b.json").read_text()) == {"value": -1}
    assert a["run"]["command"] == f"python -m benchmarks demo run --out {tmp_path}"
    assert {"date", "cpu", "torch", "kgrl"} <= set(a["run"]["machine"])
    assert "[2/3] skipped b: finished" in capsys.readouterr().out
    assert harness.run_cells([cell("a"), cell("b"), cell("c")]) == (0, 3)  # run again: nothing is made
    assert made == ["a", "c"]
    assert [r["value"] for r in harness.read_cells(tmp_path)] == [1, -1, 2]  # in name order


def test_a_cell_that_writes_its_own_output_is_finished_when_its_test_says(tmp_path):
    run_dir = tmp_path / "run"

    def train() -> None:  # as a `kgrl train` cell: writes a folder, returns nothing
        run_dir.mkdir()
        (run_dir / "done").write_text("")

    cell = harness.Cell("train", run_dir, train, done=lambda d: (d / "done").is_file())
    assert harness.run_cells([cell]) == (1, 0) and sorted(p.name for p in run_dir.iterdir()) == ["done"]
    assert harness.run_cells([cell]) == (0, 1)


def test_results_are_not_written_through_a_link(tmp_path):
    target = tmp_path / "elsewhere.json"
    target.write_text("{}")
    link = tmp_path / "result.json"
    os.symlink(target, link)
    with pytest.raises(SystemExit, match="symbolic link"):
        harness.write_json(link, {"value": 1})
    assert target.read_text() == "{}"


def test_the_default_report_gives_each_value_and_how_it_was_made(tmp_path):
    result = {
        "benchmark": "kill_resume",
        "command": "python -m benchmarks kill_resume run --trials 2",
        "machine": {"cpu": "a CPU", "cpu_count": 2, "date": "2026-01-01T00:00:00+00:00"},
        "timesteps": 4096,
        "trials": [{"pass": True}, {"pass": True}],
        "settings": {"seed": 3},
    }
    path = tmp_path / "kill_resume.json"
    path.write_text(json.dumps(result))
    text = harness.default_report("kill_resume", [tmp_path])
    assert "`python -m benchmarks kill_resume run --trials 2`" in text
    assert "on a CPU (2 cores), 2026-01-01T00:00:00+00:00" in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| value")]
    assert rows == ["| timesteps | 4096 |", "| trials | 2 values |", "| settings.seed | 3 |"]


def test_the_form_without_an_action_runs_and_records_the_harness_form(tmp_path: Path, monkeypatch):
    # `python -m benchmarks.NAME ARGS` is `python -m benchmarks NAME ARGS` (alias_main), which is `NAME run ARGS`.
    run = tmp_path / "run"
    run.mkdir()
    episode = {"weights": {"inner": [1.0], "get_key": [0.0]}, "rewards": [1.0], "events": []}
    (run / "attention.json").write_text(json.dumps({"episodes": [episode]}))
    monkeypatch.setattr("sys.argv", ["attention_phases.py", f"{run}=one", "--out", str(tmp_path)])
    assert harness.alias_main("attention_phases") == 0
    meta = json.loads((tmp_path / "attention_phases.json").read_text())["meta"]
    assert meta["command"] == f"python -m benchmarks attention_phases run {run}=one --out {tmp_path}"
