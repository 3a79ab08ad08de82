"""The header of result files (run_info) and their names (results_path, device_slug)."""

import datetime
import json
import types

import pytest

import jaxloco
from jaxloco import device_slug, results_path, run_info


def _device(platform, kind):
    return types.SimpleNamespace(platform=platform, device_kind=kind)


@pytest.mark.parametrize(
    "device, slug",
    [
        (_device("cpu", "cpu"), "cpu"),
        (_device("gpu", "NVIDIA H100 80GB HBM3"), "h100"),
        (_device("gpu", "NVIDIA H200"), "h200"),
        (_device("gpu", "NVIDIA A100-SXM4-40GB"), "a100"),
        (_device("tpu", "TPU v5 lite"), "tpu_v5_lite"),
    ],
)
def test_device_slug(device, slug):
    assert device_slug(device) == slug
    assert device_slug([device] * 4) == f"{slug}x4"


def test_run_info_fields_are_strict_json():
    info = run_info()
    for key in ("backend", "device", "device_slug", "n_devices", "host", "jax", "date"):
        assert info[key] not in (None, "")
    assert info["device_slug"] == device_slug()
    date = datetime.datetime.fromisoformat(info["date"])
    assert date.utcoffset() == datetime.timedelta(0)
    assert info["versions"]["jaxloco"] == jaxloco.__version__
    assert "git_commit" in info and "git_dirty" in info
    json.dumps(info, allow_nan=False)


def test_run_info_commit_from_environment(monkeypatch):
    monkeypatch.setenv("JAXLOCO_GIT_COMMIT", "0123abcd")
    assert run_info()["git_commit"] == "0123abcd"


def test_results_path(tmp_path, monkeypatch):
    assert results_path("bench_vhip", "h200", root=tmp_path) == tmp_path / "bench_vhip/h200.json"
    monkeypatch.setenv("JAXLOCO_RESULTS", str(tmp_path))
    assert results_path("bench_qp") == tmp_path / "bench_qp" / f"{device_slug()}.json"
    monkeypatch.delenv("JAXLOCO_RESULTS")
    assert str(results_path("bench_qp", "cpu")) == "experiments/results/bench_qp/cpu.json"
    for bad in ("../x", "a/b", "", "x y"):
        with pytest.raises(ValueError):
            results_path(bad, "cpu")
        with pytest.raises(ValueError):
            results_path("bench", bad)
