"""docs/results.md comes from docs/results/*.json through one generator, and is kept current."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest

from bench import __main__ as bench_main
from bench import results

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def group(**over: Any) -> dict[str, Any]:
    doc = {"id": "guided", "title": "guided grasps", "section": "grasp", "paper": "6/6",
           "goal": ">= 5/6", "command": "scaffold sweep guided-grasp --seeds 100-101",
           "commit": COMMIT, "date": "2026-01-02", "seeds": [100, 101], "dev_seeds": False,
           "figures": [{"name": "lifted", "kind": "rate",
                        "per_seed": [{"seed": 100, "k": 4, "n": 5},
                                     {"seed": 101, "k": 4, "n": 5}],
                        "unit": None, "goal": None, "met": True, "note": None}],
           "notes": None}
    doc.update(over)
    return doc


def write(d: Path, *docs: dict[str, Any]) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    for doc in docs:
        (d / f"{doc['id']}.json").write_text(json.dumps(doc))
    return d


def rows(text: str) -> list[list[str]]:
    out = []
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith(("| figure", "| ---")):
            out.append([c.strip() for c in line.strip("|").split(" | ")])
    return out


def test_pooled_rate_has_the_hand_computed_wilson_interval(tmp_path: Path) -> None:
    # 8/10: p 0.8, z 1.96: centre (0.8 + 0.1921) / 1.3841 = 0.7167, half 1.96 * 0.16 / 1.3841
    # = 0.2266 -> [0.4902, 0.9433]; 0/5: [0, 2 * 0.3841 / 1.7683 = 0.4345]
    zero = group(id="zero", title="zero rate", figures=[
        {"name": "none", "kind": "rate", "per_seed": [{"seed": 100, "k": 0, "n": 5}]}])
    text = results.generate(write(tmp_path / "r", group(), zero))
    (r1, r2) = rows(text)
    assert r1[0] == "guided grasps: lifted" and r1[1] == "6/6" and r1[2] == ">= 5/6 (met)"
    assert r1[3] == "0.80 [0.49, 0.94] (8/10)"
    assert r1[4] == "2 (100-101)" and "dev seeds" not in r1[4]
    assert r1[5] == f"`{COMMIT[:10]}` 2026-01-02"
    assert r1[6] == "`scaffold sweep guided-grasp --seeds 100-101`"
    assert r2[3] == "0.00 [0.00, 0.43] (0/5)"
    iv = results.pooled_rate([4, 4], [5, 5])
    assert iv.low == pytest.approx(0.4902, abs=1e-4) and iv.high == pytest.approx(0.9433,
                                                                                abs=1e-4)


def test_continuous_mean_has_the_student_t_interval(tmp_path: Path) -> None:
    # 1, 2, 3: mean 2, sd 1, t(0.975, 2) = 4.3027: half 4.3027 / sqrt(3) = 2.484
    doc = group(id="t", section="performance", seeds=[0, 1, 2], dev_seeds=True, figures=[
        {"name": "wall", "kind": "continuous", "unit": "s",
         "per_seed": [{"seed": 0, "value": 1.0}, {"seed": 1, "value": 2.0},
                      {"seed": 2, "value": 3.0}]},
        {"name": "host", "kind": "text", "text": "2 cores"}])
    (r1, r2) = rows(results.generate(write(tmp_path / "r", doc)))
    assert r1[3] == "2.00 [-0.48, 4.48] s"
    one = {"kind": "continuous", "unit": None, "per_seed": [{"seed": 100, "value": 449.3}]}
    assert results.measured(one) == "449 [449, 449] (n=1)"
    assert r2[3] == "2 cores"
    assert r1[4] == r2[4] == "3 (0-2) **dev seeds**"  # seeds 0-2 are development seeds
    # a group without seeds (a timing): per_seed's seed is only the repetition's index
    untimed = group(id="t", section="performance", seeds=[], dev_seeds=False,
                    figures=doc["figures"])
    (r1, r2) = rows(results.generate(write(tmp_path / "u", untimed)))
    assert r1[4] == "none (3 runs)" and r2[4] == "-"


def test_sections_in_order_and_dev_seeds_flagged(tmp_path: Path) -> None:
    d = write(tmp_path / "r", group(id="b", section="imitation"),
              group(id="a", section="imitation", title="alpha"),
              group(id="c", section="determinism", title="same twice", seeds=[3],
                    dev_seeds=True, figures=[{"name": "identical", "kind": "rate",
                                              "per_seed": [{"seed": 3, "k": 1, "n": 1}]}]))
    text = results.generate(d)
    assert text.index("## Determinism") < text.index("## Imitation")
    r = rows(text)
    assert [x[0] for x in r] == ["same twice: identical", "alpha: lifted",
                                 "guided grasps: lifted"]
    assert r[0][4] == "1 (3) **dev seeds**"
    assert "seeds < 100 were used for development" in text
    assert results.generate(d) == text  # deterministic


@pytest.mark.parametrize(("field", "mutate"), [
    ("figures[0].per_seed[1].k", lambda d: d["figures"][0]["per_seed"][1].update(k=6)),
    ("figures[0].kind", lambda d: d["figures"][0].update(kind="ratio")),
    ("date", lambda d: d.update(date="2026-13-01")),
    ("commit", lambda d: d.update(commit="HEAD")),
    ("dev_seeds", lambda d: d.update(seeds=[7, 100], dev_seeds=False)),
    ("figures[0].per_seed[0].seed", lambda d: d["figures"][0]["per_seed"][0].update(seed=5)),
    ("figures[0].per_seeds", lambda d: d["figures"][0].update(per_seeds=[])),
    ("title", lambda d: d.pop("title")),
])
def test_a_malformed_file_names_the_file_and_field(tmp_path: Path, field: str,
                                                   mutate: Any) -> None:
    doc = copy.deepcopy(group())
    mutate(doc)
    d = write(tmp_path / "r", doc)
    with pytest.raises(results.ResultsError) as err:
        results.load(d)
    assert err.value.field == field
    assert str(d / "guided.json") in str(err.value) and field in str(err.value)


def test_duplicate_ids_and_bad_json_are_errors(tmp_path: Path) -> None:
    d = write(tmp_path / "r", group())
    (d / "other.json").write_text(json.dumps(group()))
    with pytest.raises(results.ResultsError, match="other.json: id: 'guided' is also"):
        results.load(d)
    (d / "other.json").write_text("{nope")
    with pytest.raises(results.ResultsError, match=r"other.json: \(file\): not JSON"):
        results.load(d)


def test_command_writes_and_checks(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    d, out = write(tmp_path / "r", group()), tmp_path / "results.md"
    argv = ["results", "--dir", str(d), "--out", str(out)]
    assert bench_main.main([*argv, "--check"]) == 1  # nothing written yet
    assert bench_main.main(argv) == 0
    assert bench_main.main([*argv, "--check"]) == 0
    write(d, group(figures=[{"name": "lifted", "kind": "rate",
                             "per_seed": [{"seed": 100, "k": 5, "n": 5}]}]))
    capsys.readouterr()
    assert bench_main.main([*argv, "--check"]) == 1
    diff = capsys.readouterr().out
    assert "-| guided grasps: lifted" in diff and "+| guided grasps: lifted" in diff
    (d / "guided.json").write_text(json.dumps(group(seeds="100")))
    assert bench_main.main(argv) == 2
    assert "guided.json: seeds:" in capsys.readouterr().err


def test_empty_directory_says_no_figures_yet(tmp_path: Path) -> None:
    text = results.generate(tmp_path / "missing")
    assert "No figures are stored yet" in text and rows(text) == []


def test_the_stored_results_md_is_what_the_files_make() -> None:
    stored = results.OUTPUT.read_text() if results.OUTPUT.is_file() else ""
    assert stored == results.generate(results.RESULTS_DIR), (
        "docs/results.md is stale: run `python -m bench results`")


# --- python -m bench NAME writes runs/bench-<timestamp>/report.json ---------------------------


def test_bench_run_writes_its_report_with_provenance(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path) -> None:
    import types

    fake = types.ModuleType("bench.fakebench")
    fake.main = lambda argv: print("warming up\n" + json.dumps({"rate": 3, "argv": argv})) or 0
    broken = types.ModuleType("bench.brokenbench")
    broken.main = lambda argv: 1 / 0
    monkeypatch.setitem(__import__("sys").modules, "bench.fakebench", fake)
    monkeypatch.setitem(__import__("sys").modules, "bench.brokenbench", broken)
    monkeypatch.setattr(bench_main, "BENCHES", ("fakebench", "brokenbench"))
    assert bench_main.main(["fakebench", "--runs-dir", str(tmp_path)]) == 0
    (rep,) = tmp_path.glob("bench-*/report.json")
    doc = json.loads(rep.read_text())
    assert doc["status"] == "success" and doc["benchmarks"] == ["fakebench"]
    assert doc["results"]["fakebench"]["result"] == {"rate": 3, "argv": ["--json"]}
    assert doc["provenance"]["packages"]["numpy"] and doc["provenance"]["cpu_count"]
    # one benchmark with options of its own gets them, as `python -m bench.NAME ...` would
    seen: list = []
    fake.main = lambda argv: seen.append(argv) or 0
    assert bench_main.main(["fakebench", "--record", "--seconds", "2"]) == 0
    assert seen == [["--record", "--seconds", "2"]]
    assert bench_main.main(["brokenbench", "--runs-dir", str(tmp_path / "b")]) == 1
    (rep,) = (tmp_path / "b").glob("bench-*/report.json")
    doc = json.loads(rep.read_text())
    assert doc["status"] == "failure" and "ZeroDivisionError" in doc["results"][
        "brokenbench"]["error"]
    assert (rep.parent / "report.md").read_text().startswith("# scaffold benchmarks — FAILED")
