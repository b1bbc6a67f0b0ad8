"""The one JSON writer: standard JSON (non-finite floats as null, numpy converted), atomic."""

import json
import os

import numpy as np
import pytest

from vmenv.data.jsonio import dumps, jsonable, write_json


def _strict(constant):
    raise ValueError(constant)


def test_non_finite_floats_become_null_and_numpy_is_converted():
    obj = {"eps": [float("inf"), 2.5, -np.inf], "nan": np.nan, "arr": np.array([1.0, np.nan]),
           "i": np.int64(3), "b": np.bool_(True), 4: (1, 2), "f": np.float32(0.5)}
    text = dumps(obj)
    back = json.loads(text, parse_constant=_strict)
    assert back == {"eps": [None, 2.5, None], "nan": None, "arr": [1.0, None], "i": 3, "b": True, "4": [1, 2],
                    "f": 0.5}
    with pytest.raises(TypeError):
        jsonable({"x": object()})
    assert jsonable({"x": object()}, default=lambda o: "obj") == {"x": "obj"}


def test_write_json_is_atomic_and_replaces(tmp_path):
    path = tmp_path / "r.json"
    path.write_text("old")
    write_json(path, {"a": float("inf")})
    assert json.loads(path.read_text(), parse_constant=_strict) == {"a": None}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]
    # a failure while serialising leaves the old file and no temporary file behind
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": None}
    assert sorted(os.listdir(tmp_path)) == ["r.json"]
