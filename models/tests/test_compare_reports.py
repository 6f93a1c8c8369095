"""models/scripts/compare_reports.py: task-by-task counts, McNemar's statistics, and the refusal
of reports whose trials are not the same tasks."""
import gzip
import importlib.util
import json
import os

import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "scripts", "compare_reports.py")
spec = importlib.util.spec_from_file_location("compare_reports", SCRIPT)
cr = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cr)


def report(goals, seed_offset=0):
    eps = [{"trial": i, "dataset_index": i, "seed": 100 + i + seed_offset,
            "task": {"object": 0, "goal": 1}, "result": {"reach": True, "pick": False, "goal": g}}
           for i, g in enumerate(goals)]
    return {"scenario": "goal2cube2-push", "split": "test", "seed": 7, "steps": 200,
            "metrics": {"push": {}, "reach": {}}, "episodes": eps}


def test_discordant_pairs_and_mcnemar():
    a = report([True] * 6 + [False] * 2 + [True] * 2)
    b = report([False] * 6 + [True] * 2 + [True] * 2)
    r = cr.compare(a, b)["metrics"]
    assert (r["push"]["a"], r["push"]["b"], r["push"]["only_a"], r["push"]["only_b"]) == (8, 4, 6, 2)
    assert r["push"]["chi2"] == pytest.approx(2.0)
    assert r["push"]["p_exact"] == pytest.approx(2 * (1 + 8 + 28) / 256)  # P(X <= 2), n = 8
    assert r["reach"]["only_a"] == r["reach"]["only_b"] == 0 and r["reach"]["p_exact"] == 1.0


def test_first_n_trials_and_unpaired_reports_are_refused(tmp_path):
    long, short = report([True] * 10), report([False] * 4)
    assert cr.compare(long, short)["trials"] == 4
    assert cr.compare(long, short, first=3)["metrics"]["push"]["only_a"] == 3
    with pytest.raises(ValueError, match="--first 5"):
        cr.compare(long, short, first=5)
    with pytest.raises(ValueError, match="not paired"):
        cr.compare(long, report([True] * 10, seed_offset=1))
    other = report([True] * 10)
    other["split"] = "val"
    with pytest.raises(ValueError, match="differ in split"):
        cr.compare(long, other)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert cr.main([str(bad), str(bad)]) == 2


def test_only_trials_both_reports_finished_are_paired():
    a, b = report([True] * 6), report([False] * 6)
    b["episodes"][2]["aborted"] = True  # stopped in trial 2: its result is not an outcome
    del b["episodes"][5]  # never run
    r = cr.compare(a, b)
    assert r["trials"] == 4 and r["metrics"]["push"]["only_a"] == 4
    with pytest.raises(ValueError, match="6 and 4 finished trials, 4 of them in both"):
        cr.compare(a, b, first=5)


def test_from_trial_leaves_out_the_tasks_a_model_was_selected_on():
    a = report([True] * 4 + [False] * 6)
    b = report([False] * 10)
    r = cr.compare(a, b, from_trial=4)
    assert r["trials"] == 6 and r["metrics"]["push"]["a"] == 0 and r["metrics"]["push"]["only_a"] == 0
    assert cr.compare(a, b, first=2, from_trial=3)["metrics"]["push"]["only_a"] == 1  # trials 3, 4


def test_a_gzipped_report_reads_as_the_plain_one(tmp_path):
    plain, packed = tmp_path / "a.json", tmp_path / "a.json.gz"
    plain.write_text(json.dumps(report([True, False])))
    with gzip.open(packed, "wt") as f:
        f.write(plain.read_text())
    assert cr.load(str(packed)) == cr.load(str(plain))
    (tmp_path / "bad.json.gz").write_bytes(b"not gzip")
    with pytest.raises(ValueError, match="bad.json.gz: not a readable eval report"):
        cr.load(str(tmp_path / "bad.json.gz"))
