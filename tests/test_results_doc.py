"""docs/results.md is rendered from a report.json: every number in it comes from the report."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from gpc_bringup.report import build_report
from gpc_bringup.results_doc import main, render

PAPER = ("config/paper.yaml",)


@pytest.fixture(scope="module")
def report_json(offline_run, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    runs = [offline_run(PAPER, mode)[0] for mode in ("nr", "rls")]
    build_report(runs, out, extra={"layout": "offline", "config": ["paper.yaml"]}, figures=False)
    return out / "report.json"


def test_results_document_carries_the_reports_numbers(report_json: Path) -> None:
    report = json.loads(report_json.read_text())
    text = render(report, "report.json")
    assert "The run is **valid**" in text
    for label in ("nr", "rls"):
        overall = report[label]["overall"]
        assert f"{overall['final_error_max_abs_rad']:.2g}" in text
        assert f"{overall['track_max_motion_max_rad']:.2g}" in text
    assert "| paper nr | 0 | 0.0193 |" in text, "the paper's Table III row"


def test_results_cli_writes_the_file_and_refuses_a_bad_report(report_json: Path, tmp_path: Path) -> None:
    out = tmp_path / "results.md"
    assert main([str(report_json), "-o", str(out)]) == 0
    assert out.read_text() == render(json.loads(report_json.read_text()), report_json.name)
    bad = tmp_path / "bad.json"
    bad.write_text("not json")
    assert main([str(bad), "-o", str(out)]) == 2


def test_results_check_passes_a_current_file_and_fails_a_stale_one(report_json: Path, tmp_path: Path) -> None:
    out = tmp_path / "results.md"
    assert main([str(report_json), "-o", str(out), "--check"]) == 1, "a missing file is not current"
    assert not out.exists(), "--check writes nothing"
    assert main([str(report_json), "-o", str(out)]) == 0
    assert main([str(report_json), "-o", str(out), "--check"]) == 0
    out.write_text(out.read_text().replace("valid", "VALID", 1))
    stale = out.read_text()
    assert main([str(report_json), "-o", str(out), "--check"]) == 1
    assert out.read_text() == stale, "--check leaves a stale file as it is"


def test_shipped_results_are_the_shipped_report_and_the_readme_quotes_them() -> None:
    docs = Path(__file__).resolve().parents[1] / "docs"
    report = json.loads((docs / "results.json").read_text())
    text = (docs / "results.md").read_text()
    assert text == render(report, "results.json"), "docs/results.md is stale: gpc_results docs/results.json"
    assert report["valid"] is True
    readme = (docs.parent / "README.md").read_text()
    for label in ("nr", "rls"):
        final = f"{report[label]['overall']['final_error_max_abs_rad']:.1e}"
        assert final in readme, f"the README's {label} final error is not the shipped report's {final}"
