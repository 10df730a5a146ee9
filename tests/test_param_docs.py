"""docs/parameters.md is generated from the nodes' parameter tables and must not be stale."""
from __future__ import annotations

from pathlib import Path

from gpc_bringup.param_docs import main, node_tables, render

DOC = Path(__file__).resolve().parents[1] / "docs" / "parameters.md"


def test_parameter_document_is_generated_from_the_tables() -> None:
    assert DOC.read_text() == render(), "docs/parameters.md is stale: run python -m gpc_bringup.param_docs"


def test_every_parameter_of_every_node_is_documented_with_its_default() -> None:
    text = DOC.read_text()
    for _exe, _node, table in node_tables():
        for name, spec in table.items():
            assert f"| `{name}` | {spec.type_name} | `{spec.default!r}` |" in text, name


def test_check_mode_reports_a_stale_file(tmp_path: Path) -> None:
    stale = tmp_path / "parameters.md"
    stale.write_text("old\n")
    assert main(["--check", "-o", str(stale)]) == 1
    assert main(["-o", str(stale)]) == 0
    assert main(["--check", "-o", str(stale)]) == 0
