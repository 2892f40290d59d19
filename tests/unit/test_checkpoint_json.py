"""A checkpoint's one JSON encoding of numpy values (its logger state and HER's info dicts)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from kgrl.experiments.checkpoints import _from_json, _to_json


def _round_trip(value):
    return _from_json(json.loads(json.dumps(_to_json(value))))


def test_numpy_values_come_back_with_their_dtype_and_shape():
    value = {
        "is_success": np.float32(1.0),
        "steps": np.int64(7),
        "goal": np.arange(6, dtype=np.float32).reshape(2, 3),
        "nested": [np.bool_(True), (1, "a", None), {"k": np.float16(0.5)}],
    }
    back = _round_trip(value)
    assert back["is_success"].dtype == np.float32 and back["steps"].dtype == np.int64
    assert back["goal"].dtype == np.float32 and back["goal"].shape == (2, 3)
    assert back["goal"].tolist() == value["goal"].tolist()
    assert back["nested"][0] is np.True_ and back["nested"][1] == [1, "a", None]
    assert back["nested"][2]["k"].dtype == np.float16


def test_a_zero_dimensional_tensor_is_written_as_its_numpy_scalar():
    assert _to_json(th.tensor(0.25, dtype=th.float32)) == {"numpy": "<f4", "value": 0.25}


def test_the_forms_earlier_checkpoints_wrote_still_read():
    # logger.json: plain numbers, and numpy scalars tagged {"numpy", "value"}; replay_buffer.json's infos: the
    # ndarray, dict and list tags.
    assert _from_json(1.5) == 1.5
    assert _from_json({"numpy": "<f8", "value": 2.0}).dtype == np.float64
    info = {"dict": [["is_success", {"ndarray": "<f4", "shape": [1], "values": [1.0]}], ["n", {"list": [1, 2]}]]}
    back = _from_json(info)
    assert back["is_success"].dtype == np.float32 and back["n"] == [1, 2]


def test_an_object_json_cannot_hold_is_refused():
    with pytest.raises(TypeError, match="object"):
        _to_json(object())


def test_an_untagged_dict_or_list_is_itself():
    # An earlier kgrl wrote a logged dict or list as it was; a dict of the data is tagged now, so that one
    # with the keys of a tag cannot be mistaken for it.
    assert _from_json({"a": 1}) == {"a": 1} and _from_json([1, 2]) == [1, 2]
    assert _round_trip({"numpy": "<f4", "value": 1.0}) == {"numpy": "<f4", "value": 1.0}
