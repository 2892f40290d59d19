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
