"""A sweep's statuses: an enum whose values are what its record and messages say."""

from __future__ import annotations

import json

from kgrl.reproduce.sweep import UNFINISHED, Status


def test_a_status_is_written_and_said_as_its_value():
    assert json.dumps({"status": Status.NOT_RUN}) == '{"status": "not run"}'
    assert f"{Status.INTERRUPTED}: cell" == "interrupted: cell"


def test_a_status_read_back_from_a_record_compares_as_the_enum():
    read = json.loads(json.dumps([Status.FAILED, Status.DONE]))
    assert [s in UNFINISHED for s in read] == [True, False]
    assert Status(read[0]) is Status.FAILED


def test_a_records_task_line_round_trips_and_an_old_or_partial_one_reads_with_defaults():
    from kgrl.reproduce.sweep import Status, TaskRecord

    line = {"cell_id": "c", "seed": 1, "run_dir": "runs/c/s1", "status": "interrupted", "error": "stopped"}
    record = TaskRecord.from_dict({**line, "unknown_key": 3, "overrides": "not a mapping"})
    assert record.status is Status.INTERRUPTED and record.overrides == {} and record.deps == {}
    assert TaskRecord.from_dict(record.to_dict()) == record
    assert record.to_dict()["status"] == "interrupted"  # written as its plain value
    import dataclasses

    from kgrl.reproduce.spec import Task
    from kgrl.reproduce.sweep import _missing_task_fields

    assert set(_missing_task_fields()) == {f.name for f in dataclasses.fields(Task)}  # every field has its empty value
    unknown = TaskRecord.from_dict({"cell_id": "c", "seed": 0, "run_dir": "r", "status": "exploded"})
    assert unknown.status is Status.NOT_RUN


def test_a_damaged_sweep_record_is_kept_aside_and_a_new_one_starts(tmp_path, capsys):
    from pathlib import Path

    from kgrl.reproduce.spec import expand, load_experiment
    from kgrl.reproduce.sweep import record_sweep

    exp = load_experiment(str(Path(__file__).parents[1] / "data" / "tiny_experiment.yml"))
    tasks = expand(exp, tmp_path)
    path = record_sweep(tmp_path, exp, tasks, [], 1.0, 1, "first")
    path.write_text('{"experiment": "tiny", "tasks": [')  # cut short
    assert record_sweep(tmp_path, exp, tasks, [], 1.0, 1, "second") == path
    (aside,) = path.parent.glob(f"{path.name}.damaged-*")  # not *.json, which kgrl report reads
    assert aside.read_text() == '{"experiment": "tiny", "tasks": ['
    assert [c["command"] for c in json.loads(path.read_text())["commands"]] == ["second"]
    assert str(aside) in capsys.readouterr().err
