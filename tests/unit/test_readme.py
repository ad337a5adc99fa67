"""The documented key space is the one the schemas print, and the README's test command is CI's."""

from pathlib import Path

from services.contracts.keys.__main__ import REGENERATE, key_table, keys_doc, main

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
KEYS = ROOT / "docs" / "keys.md"


def test_keys_doc_matches_schemas() -> None:
    assert KEYS.read_text() == keys_doc(), f"docs/keys.md is stale: run `{REGENERATE}`"


def test_keys_doc_holds_the_key_table_and_the_readme_links_it() -> None:
    assert key_table() in KEYS.read_text()
    assert "docs/keys.md" in README.read_text()


def test_check_flag_tells_stale_from_current(tmp_path: Path) -> None:
    doc = tmp_path / "keys.md"
    assert main(["--write", str(doc)]) == 0
    assert main(["--check", str(doc)]) == 0
    doc.write_text(doc.read_text().replace("| sim |", "| nobody |", 1))
    assert main(["--check", str(doc)]) == 1


def test_readme_quick_start_test_command_is_what_ci_runs() -> None:
    ci = (README.parent / ".ci" / "run").read_text()
    assert "python -m pytest -n 2 tests" in README.read_text()
    assert "python -m pytest -n 2 tests" in ci
