"""Multi-process sweeps (beyond one host) on CPU: two local processes.

The test launches ``jaxloco sweep vhip ... --coordinator 127.0.0.1:<port> --num-processes 2
--process-id i`` as two subprocesses (``jax.distributed.initialize``, gloo CPU collectives,
2 forced host devices each: a global mesh of 4 devices over 2 processes) and, at the same time,
the same sweep in one process with 4 forced host devices. Same seed and chunk layout.

Compared: the Parquet datasets column by column. Booleans (balanced, closed_form,
near_boundary, fell, finished), integers (index, steps) and the sampled initial states must be
equal exactly; float outcomes within FLOAT_RTOL (+ FLOAT_ATOL) -- observed bitwise equal, since
every device runs the same per-device program on the same worlds. summary.json: the agreement
counts must be equal; only timings and ``n_processes`` may differ. The slow test resumes the
two-process sweep after deleting one chunk and checks that a different sweep in the folder
makes both processes exit with status 2.
"""

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from jaxloco import sweeps
from jaxloco.sweeps import store as io

FLOAT_RTOL = 1e-6
FLOAT_ATOL = 1e-7
SAMPLES = 2000
CHUNK = 1000
SEED = 3
TIMEOUT_S = 240
SUMMARY_MAY_DIFFER = {
    "n_processes",
    "wall_time_s",
    "rollout_time_s",
    "compile_time_s",
    "rollouts_per_s",
    "steps_per_s",
}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(n_devices: int) -> dict:
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env["XLA_FLAGS"] = " ".join([*flags, f"--xla_force_host_platform_device_count={n_devices}"])
    env["JAX_PLATFORMS"] = "cpu"
    return env


def _sweep_cmd(out) -> list[str]:
    return [
        sys.executable,
        "-m",
        "jaxloco.cli",
        "sweep",
        "vhip",
        f"--samples={SAMPLES}",
        f"--chunk-size={CHUNK}",
        f"--seed={SEED}",
        "--no-progress",
        "--no-plot",
        f"--out={out}",
    ]


def _two_processes(out, *extra) -> dict:
    coord = f"127.0.0.1:{_free_port()}"
    return {
        f"p{i}": subprocess.Popen(
            [
                *_sweep_cmd(out),
                *extra,
                f"--coordinator={coord}",
                "--num-processes=2",
                f"--process-id={i}",
            ],
            env=_env(2),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    }


def _wait(procs: dict) -> dict:
    logs = {}
    try:
        for name, p in procs.items():
            out, err = p.communicate(timeout=TIMEOUT_S)
            logs[name] = (p.returncode, out, err)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return logs


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("distributed")
    procs = _two_processes(tmp / "multi")
    procs["single"] = subprocess.Popen(
        _sweep_cmd(tmp / "single"),
        env=_env(4),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    logs = _wait(procs)
    for name, (rc, out, err) in logs.items():
        assert rc == 0, f"{name} exited {rc}:\n{out[-2000:]}\n{err[-4000:]}"
    return tmp, logs


def _assert_same_datasets(dir_a, dir_b) -> dict:
    a, b = io.read_outcomes(dir_a), io.read_outcomes(dir_b)
    assert set(a) == set(b) and len(a["index"]) == SAMPLES
    np.testing.assert_array_equal(np.sort(a["index"]), np.arange(SAMPLES))
    oa, ob = np.argsort(a["index"]), np.argsort(b["index"])
    n_float = 0
    for col in a:
        x, y = a[col][oa], b[col][ob]
        assert x.dtype == y.dtype, col
        if x.dtype.kind in "biu" or col in sweeps.VHIP_STATE:
            np.testing.assert_array_equal(x, y, err_msg=col)
        else:
            n_float += 1
            np.testing.assert_allclose(x, y, rtol=FLOAT_RTOL, atol=FLOAT_ATOL, err_msg=col)
    assert n_float >= 5
    return a


def test_only_process_zero_reports(runs):
    """stdout: the summary line on process 0, nothing on process 1. gloo's connection
    messages (native, written from several threads at once) go to stderr."""
    _, logs = runs
    lines = logs["p0"][1].splitlines()
    assert len(lines) == 1 and lines[0].startswith("vhip sweep: 2000 samples on cpu: 4 x cpu")
    assert logs["p1"][1] == ""
    assert "[Gloo]" in logs["p0"][2] + logs["p1"][2]


def test_two_process_dataset_equals_single_process_dataset(runs):
    tmp, _ = runs
    a = _assert_same_datasets(tmp / "multi", tmp / "single")
    assert a["balanced"].any() and not a["balanced"].all()  # both outcomes occur
    # the chunk layout (one Parquet file per chunk) is the single-process one
    parts = sorted(p.name for p in (tmp / "multi" / io.OUTCOMES).iterdir())
    assert parts == sorted(p.name for p in (tmp / "single" / io.OUTCOMES).iterdir())
    assert len(parts) == SAMPLES // CHUNK


def test_two_process_summary_equals_single_process_summary(runs):
    tmp, _ = runs
    sa = json.loads((tmp / "multi" / "summary.json").read_text())
    sb = json.loads((tmp / "single" / "summary.json").read_text())
    assert sa["n_processes"] == 2 and sb["n_processes"] == 1
    assert sa["n_devices"] == sb["n_devices"] == 4
    assert sa["counts"]["samples"] == SAMPLES and sa["counts"] == sb["counts"]
    differ = {k for k in set(sa) | set(sb) if sa.get(k) != sb.get(k)}
    assert differ <= SUMMARY_MAY_DIFFER, differ - SUMMARY_MAY_DIFFER
    manifest_a = json.loads((tmp / "multi" / "manifest.json").read_text())
    manifest_b = json.loads((tmp / "single" / "manifest.json").read_text())
    assert manifest_a == manifest_b


def test_distributed_flags_are_validated():
    from jaxloco.rollout import distributed as dist

    with pytest.raises(ValueError, match="go together"):
        dist.initialize("127.0.0.1:1234", None, None)
    with pytest.raises(ValueError, match="process-id"):
        dist.initialize("127.0.0.1:1234", 2, 2)
    with pytest.raises(ValueError, match="HOST:PORT"):
        dist.initialize("localhost", 2, 0)
    assert dist.initialize() is False  # nothing asked: single process, no-op


@pytest.mark.slow
def test_two_process_resume_and_refusal(runs):
    tmp, _ = runs
    (tmp / "multi" / io.OUTCOMES / "part-000001.parquet").unlink()
    logs = _wait(_two_processes(tmp / "multi"))
    assert all(rc == 0 for rc, _, _ in logs.values()), logs
    s = json.loads((tmp / "multi" / "summary.json").read_text())
    assert s["chunks_resumed"] == 1 and s["rollouts_computed"] == CHUNK
    _assert_same_datasets(tmp / "multi", tmp / "single")
    # a different sweep in the folder: process 0 refuses, and process 1 stops too
    logs = _wait(_two_processes(tmp / "multi", f"--seed={SEED + 1}"))
    assert logs["p0"][0] == 2 and "holds a different sweep" in logs["p0"][2]
    assert logs["p1"][0] == 2 and "failed on process 0" in logs["p1"][2]
