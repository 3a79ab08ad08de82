"""experiments/report.py draws its figures from the committed result files, and those files
follow the layout ``experiments/results/<benchmark>/<device>.json`` in strict JSON."""

import importlib.util
import json
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results"
DEVICES = {"cpu", "h100", "h200"}
# Folders of command outputs and plan files, and the report itself, are not <device>.json.
FOLDERS = {"vhip_roa", "stand", "minlp_plans", "minlp_fig_5_7", "report"}


def _strict(path):
    def reject(constant):
        raise ValueError(f"{path}: {constant}")

    return json.loads(path.read_text(), parse_constant=reject)


def test_result_files_are_named_by_benchmark_and_device():
    assert not [p.name for p in RESULTS.iterdir() if p.is_file()], "files outside a benchmark"
    for folder in sorted(p for p in RESULTS.iterdir() if p.is_dir()):
        if folder.name in FOLDERS:
            continue
        for path in folder.iterdir():
            # <device>.json / .png, or an artefact of that run: <device>_<what> (a policy)
            device = path.stem.split("_")[0]
            assert device in DEVICES, path.relative_to(RESULTS)
    for path in RESULTS.rglob("*"):
        rel = str(path.relative_to(RESULTS))
        assert not re.search(r"_s\d|_run\d|_partial|_attempt", rel), rel


def test_result_files_are_strict_json():
    for path in RESULTS.rglob("*.json"):
        if "minlp_plans" not in path.parts:
            _strict(path)


def _report_module():
    spec = importlib.util.spec_from_file_location("report", ROOT / "experiments" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_report_draws_every_figure(tmp_path, capsys):
    assert _report_module().main(["--out", str(tmp_path)]) == 0
    assert "wrote" in capsys.readouterr().out
    for name in ("throughput", "qp", "closed_loop", "chapter4"):
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000, name
    lines = (tmp_path / "headlines.md").read_text().splitlines()
    assert len(lines) >= 5
    for line in lines:
        assert re.search(r"(CPU|H100|H200).*\d{4}-\d{2}-\d{2}", line), line
