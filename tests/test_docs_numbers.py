"""Every measured number in README.md and docs/*.md is rendered from benchmarks/results/*.json.

``benchmarks/docs_tables.py`` renders the blocks between ``<!-- results: NAME -->`` and
``<!-- /results -->``; these tests fail, naming the block, when a doc's text differs from what the
results files give (regenerate with ``python benchmarks/docs_tables.py``).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "docs_tables.py"


def _load():
    spec = importlib.util.spec_from_file_location("docs_tables", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


docs_tables = _load()


def _copy_tree(tmp_path: Path) -> Path:
    """README.md, docs/ and benchmarks/results/ copied under tmp_path (the layout `run` reads)."""
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copytree(ROOT / "benchmarks" / "results", tmp_path / "benchmarks" / "results",
                    ignore=shutil.ignore_patterns("*.png"))  # fmt: skip
    return tmp_path


def test_docs_match_the_results_files() -> None:
    differing = docs_tables.run(check=True)
    assert not differing, (
        "README/docs numbers differ from benchmarks/results/*.json in: "
        + ", ".join(differing)
        + " (run `python benchmarks/docs_tables.py`)"
    )


def test_every_doc_with_numbers_has_blocks() -> None:
    """The README and the docs that quote measurements carry generated blocks."""
    for name in ("README.md", "docs/control.md", "docs/ray.md", "docs/agents.md"):
        text = (ROOT / name).read_text()
        assert docs_tables.BLOCK.search(text), f"{name} has no results block"


def test_check_mode_fails_when_a_result_changes(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path)
    assert docs_tables.run(check=True, root=root) == []
    path = root / "benchmarks" / "results" / "control.json"
    data = json.loads(path.read_text())
    data["paper"]["adaptive_smc"]["water"]["seed_0"]["position_max"][0] = 0.5
    path.write_text(json.dumps(data))
    differing = docs_tables.run(check=True, root=root)
    assert "README.md: control-table" in differing
    # Check mode wrote nothing; the rewrite mode then makes the check pass again.
    assert "0.500 / " not in (root / "README.md").read_text()
    assert docs_tables.run(check=False, root=root) == differing
    assert "| 0.500 / " in (root / "README.md").read_text()
    assert docs_tables.run(check=True, root=root) == []


def test_check_mode_names_an_edited_doc_number(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path)
    readme = root / "README.md"
    text = readme.read_text()
    start = text.index("<!-- results: physics-dt-table -->")
    end = text.index("<!-- /results -->", start)
    block = text[start:end]
    edited = block.replace(" m |", " mm |", 1)
    assert edited != block
    readme.write_text(text[:start] + edited + text[end:])
    assert docs_tables.run(check=True, root=root) == ["README.md: physics-dt-table"]


def test_cli_check_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = _copy_tree(tmp_path)
    assert docs_tables.main(["--check"], root=root) == 0
    path = root / "benchmarks" / "results" / "ray.json"
    data = json.loads(path.read_text())
    data["throughput"]["sb3_ppo"]["env_steps_per_s"] *= 2
    path.write_text(json.dumps(data))
    assert docs_tables.main(["--check"], root=root) == 1
    assert "README.md: ray-table" in capsys.readouterr().out


def test_unknown_block_is_an_error(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path)
    (root / "docs" / "extra.md").write_text(
        "<!-- results: no-such-table -->\nx\n<!-- /results -->\n"
    )
    with pytest.raises(ValueError, match="no-such-table"):
        docs_tables.run(check=True, root=root)


def test_formats() -> None:
    assert docs_tables.sig(781.2) == "781"
    assert docs_tables.sig(2.2614) == "2.26"
    assert docs_tables.sig(0.0054321, 2) == "0.0054"
    assert docs_tables.pm(0.00543, 0.00071) == "0.00543 ± 0.00071"
    assert docs_tables.pm(32.9, 8.4) == "32.9 ± 8.4"
    assert docs_tables.rate(2100427) == "2.10 M"
    assert docs_tables.rate(133556) == "134 k"
