"""The README's key table is the one the schemas print: the README stays true."""

from pathlib import Path

from services.common.schemas.__main__ import key_table

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_key_table_matches_schemas() -> None:
    assert key_table() in README.read_text(), (
        "README key table is stale: replace it with `python -m services.common.schemas`"
    )


def test_readme_quick_start_test_command_is_what_ci_runs() -> None:
    ci = (README.parent / ".ci" / "run").read_text()
    assert "python -m pytest -n 2 tests" in README.read_text()
    assert "python -m pytest -n 2 tests" in ci
