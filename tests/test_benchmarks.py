"""The shared benchmark output helper."""

from __future__ import annotations

import json

import pytest

from benchmarks._report import write_json


def test_write_json_is_atomic(tmp_path, monkeypatch):
    path = write_json(tmp_path / "out", "suite.json", {"fps": 1.5})
    assert json.loads(path.read_text()) == {"fps": 1.5}
    # A result that cannot be serialised leaves the previous file and no temporary behind.
    with pytest.raises(TypeError):
        write_json(tmp_path / "out", "suite.json", {"bad": object()})
    assert json.loads(path.read_text()) == {"fps": 1.5}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["suite.json"]
