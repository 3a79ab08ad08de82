"""Result files: strict JSON, atomic writes, the umask's mode."""

import json
import math
import os
import stat

import jax.numpy as jnp
import numpy as np
import pytest

from jaxloco import files


def _strict_loads(text):
    def refuse(name):
        raise ValueError(f"non-strict JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_values_become_null_and_arrays_plain():
    doc = {
        "nan": float("nan"),
        "inf": np.float32(np.inf),
        "arr": np.array([1.0, np.nan, -np.inf]),
        "jax": jnp.array([2, 3]),
        "nested": [{"x": np.int64(4), "ok": np.bool_(True)}],
    }
    back = _strict_loads(files.dumps(doc))
    assert back == {
        "nan": None,
        "inf": None,
        "arr": [1.0, None, None],
        "jax": [2, 3],
        "nested": [{"x": 4, "ok": True}],
    }


def test_write_json_uses_the_umask_mode_and_leaves_no_temporary(tmp_path):
    old = os.umask(0o022)
    try:
        path = files.write_json(tmp_path / "sub" / "doc.json", {"a": math.inf})
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert _strict_loads(path.read_text()) == {"a": None}
    assert sorted(p.name for p in path.parent.iterdir()) == ["doc.json"]


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = files.write_json(tmp_path / "doc.json", {"a": 1})

    class Unserialisable:
        pass

    with pytest.raises(TypeError):
        files.write_json(path, {"a": Unserialisable()})
    assert _strict_loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["doc.json"]
