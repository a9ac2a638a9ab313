"""Output files: written whole or not at all."""

import json

import numpy as np
import pytest

from jaxbal.io import write_json


def test_write_json_replaces_the_file_whole_or_leaves_it(tmp_path):
    """``write_json`` writes strict JSON (non-finite floats as strings) and leaves no temporary
    file; when the object cannot be written, an existing file keeps its old content and no
    new file appears."""
    p = tmp_path / "out.json"
    write_json(p, {"x": np.arange(3), "bad": float("nan")})
    assert json.loads(p.read_text()) == {"x": [0, 1, 2], "bad": "nan"}
    assert [f.name for f in tmp_path.iterdir()] == ["out.json"]
    with pytest.raises(TypeError):
        write_json(p, {"x": object()})
    assert json.loads(p.read_text())["x"] == [0, 1, 2]
    with pytest.raises(TypeError):
        write_json(tmp_path / "new.json", {"x": object()})
    assert not (tmp_path / "new.json").exists()
