"""`verify --compare`: two runs' verdicts paired by trial, on hand-built results."""

import json

import numpy as np
import pytest
from scipy.stats import binomtest, wilcoxon

from barrierless.apps.cli import main
from barrierless.verification.compare import compare_runs, mcnemar_exact_p, paired_trials
from barrierless.verification.engine import RESULTS_FILE, RUN_FILE
from barrierless.verification.judgement import PROPERTIES


def _result(index, *, walkers=None, separation=0.5, violated=()):
    return {
        "index": index,
        "walkers": walkers if walkers is not None else [{"bearing_deg": float(index)}],
        "verdict": {
            "violations": {p: p in violated for p in PROPERTIES},
            "min_separation_m": separation,
        },
    }


def _run(rows):
    return {r["index"]: r for r in rows}


def test_identical_runs_agree_everywhere():
    rows = [
        _result(i, separation=0.1 * i, violated=("stop_time",) * (i % 3 == 0)) for i in range(9)
    ]
    c = compare_runs(_run(rows), _run(rows))
    assert c["trials"] == {"paired": 9, "different_walkers": 0, "only_a": 0, "only_b": 0}
    assert c["properties"]["stop_time"] == {
        "a": 3,
        "b": 3,
        "both": 3,
        "only_a": 0,
        "only_b": 0,
        "mcnemar_p": 1.0,
        "examples": {"only_a": [], "only_b": []},
    }
    s = c["min_separation"]
    assert (s["equal"], s["max_abs_m"], s["wilcoxon_p"], s["largest"]) == (9, 0.0, 1.0, [])
    assert c["verdicts"] == {"equal": 9, "fields": {}}


def test_verdicts_are_compared_in_every_field():
    """Fields beyond the properties and the least separation (a margin, a latency) count, and a
    field one verdict lacks differs."""
    a = _run([_result(i) for i in range(6)])
    b = _run([_result(i) for i in range(6)])
    for i in range(6):
        a[i]["verdict"]["stop_margin_m"] = b[i]["verdict"]["stop_margin_m"] = 0.1 * i
    b[2]["verdict"]["stop_margin_m"] = 0.25
    b[4]["verdict"]["stop_margin_m"] = 0.3
    b[4]["verdict"]["min_separation_m"] = 0.45
    del b[5]["verdict"]["stop_margin_m"]
    b[3]["verdict"]["red_entries"] = []
    v = compare_runs(a, b)["verdicts"]
    assert v == {
        "equal": 2,
        "fields": {"min_separation_m": 1, "red_entries": 1, "stop_margin_m": 3},
    }


def test_discordant_trials_are_counted_and_tested():
    a = _run([_result(i, violated=("contact",) * (i < 3)) for i in range(20)])
    b = _run([_result(i, violated=("contact",) * (i < 3 or i >= 12)) for i in range(20)])
    b[1]["verdict"]["violations"]["contact"] = False  # one the other way
    c = compare_runs(a, b)["properties"]["contact"]
    assert (c["a"], c["b"], c["both"], c["only_a"], c["only_b"]) == (3, 10, 2, 1, 8)
    assert c["examples"] == {"only_a": [1], "only_b": [12, 13, 14, 15, 16]}
    assert c["mcnemar_p"] == pytest.approx(binomtest(1, 9, 0.5).pvalue)
    assert mcnemar_exact_p(0, 0) == 1.0
    assert mcnemar_exact_p(0, 10) < 0.01


def test_a_property_one_run_did_not_judge_is_left_out():
    a = _run([_result(i) for i in range(4)])
    b = _run([_result(i) for i in range(4)])
    for row in b.values():
        del row["verdict"]["violations"]["stop_time"]
    assert list(compare_runs(a, b)["properties"]) == [p for p in PROPERTIES if p != "stop_time"]


def test_least_separation_differences():
    rng = np.random.default_rng(1)
    base = rng.uniform(0.1, 0.5, 30)
    shift = np.where(np.arange(30) < 10, 0.0, rng.normal(-0.01, 0.005, 30))
    a = _run([_result(i, separation=float(base[i])) for i in range(30)])
    b = _run([_result(i, separation=float(base[i] + shift[i])) for i in range(30)])
    s = compare_runs(a, b)["min_separation"]
    difference = np.array([b[i]["verdict"]["min_separation_m"] - base[i] for i in range(30)])
    assert s["equal"] == 10
    assert s["mean_m"] == pytest.approx(difference.mean())
    assert s["max_abs_m"] == pytest.approx(np.abs(difference).max())
    assert s["wilcoxon_p"] == pytest.approx(wilcoxon(difference[difference != 0]).pvalue)
    assert s["wilcoxon_p"] < 0.001
    assert s["largest"][0]["index"] == int(np.argmax(np.abs(difference)))


def test_only_trials_with_the_same_walkers_pair():
    a = _run([_result(i) for i in range(6)])
    b = _run([_result(i) for i in range(2, 8)])
    b[3] = _result(3, walkers=[{"bearing_deg": 99.0}])
    split = paired_trials(a, b)
    assert split == {
        "paired": [2, 4, 5],
        "different_walkers": [3],
        "only_a": [0, 1],
        "only_b": [6, 7],
    }
    with pytest.raises(ValueError, match="cannot be paired"):
        compare_runs(_run([_result(0)]), _run([_result(0, walkers=[])]))


def _write_run(folder, rows):
    folder.mkdir()
    (folder / RUN_FILE).write_text(
        json.dumps({"scenario_yaml": "{}", "seed": 1, "duration_s": 10.0, "key": "k"})
    )
    (folder / RESULTS_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_the_command_prints_and_writes_the_comparison(tmp_path, capsys):
    _write_run(tmp_path / "a", [_result(i, violated=("stop_time",) * (i == 2)) for i in range(5)])
    _write_run(tmp_path / "b", [_result(i, separation=0.4) for i in range(5)])
    assert main(["verify", "--compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "5 paired trials" in out and "stop_time" in out
    written = json.loads((tmp_path / "b" / "compare_a.json").read_text())
    assert written["properties"]["stop_time"]["only_a"] == 1
    assert written["min_separation"]["equal"] == 0
    # Not a run folder: a clean error naming it.
    (tmp_path / "c").mkdir()
    assert main(["verify", "--compare", str(tmp_path / "a"), str(tmp_path / "c")]) != 0
    assert "not a verification run folder" in capsys.readouterr().err
