"""Candidate naming and score reuse of models/scripts/select_checkpoint.py (the closed-loop part
needs hil_sim and is exercised by the model cards' commands)."""
import importlib.util
import json
import os

import pytest

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "scripts", "select_checkpoint.py")
spec = importlib.util.spec_from_file_location("select_checkpoint", SCRIPT)
select_checkpoint = importlib.util.module_from_spec(spec)
spec.loader.exec_module(select_checkpoint)


def touch(path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    open(path, "wb").close()
    return str(path)


def test_candidates_from_a_sibling_run_get_their_own_names(tmp_path):
    run, sibling = tmp_path / "run-a", tmp_path / "run-b"
    own = touch(run / "step_24000.pt")
    other = touch(sibling / "step_24000.pt")
    base = touch(tmp_path / "base" / "model.onnx")
    got = select_checkpoint.candidates(str(run), ["step_24000.pt", other, base])
    assert got == [(own, "step_24000"), (other, "run-b.step_24000"), (base, "base.model")]
    assert len({name for _, name in got}) == 3  # no export or report overwrites another


def test_default_candidates_are_the_kept_steps_in_order_then_best_and_last(tmp_path):
    for n in ("step_8000.pt", "step_12000.pt", "best.pt", "last.pt"):
        touch(tmp_path / n)
    names = [n for _, n in select_checkpoint.candidates(str(tmp_path), None)]
    assert names == ["step_8000", "step_12000", "best", "last"]


def test_a_moving_average_is_scored_beside_the_raw_weights_of_its_step(tmp_path):
    key = select_checkpoint.same_weights_key
    run = str(tmp_path / "run")
    raw, last = key(f"{run}/step_20000.pt", {"step": 20000}), key(f"{run}/last.pt", {"step": 20000})
    avg = key(f"{run}/ema_last.pt", {"step": 20000, "ema": 0.9998})
    assert raw == last  # last.pt after the final kept step: the same weights, scored once
    assert avg != raw and avg == key(f"{run}/ema_step_20000.pt", {"step": 20000, "ema": 0.9998})
    assert key(str(tmp_path / "other" / "step_20000.pt"), {"step": 20000}) != raw


def test_a_missing_candidate_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no such checkpoint: .*nope.pt"):
        select_checkpoint.candidates(str(tmp_path), [str(tmp_path / "nope.pt")])


def selection(path, report, **over):
    sel = {"scenario": "goal2cube2-pick", "split": "val", "trials": 200, "seed": 7,
           "candidates": [{"checkpoint": "x.pt", "sha256": "ab" * 32, "report": str(report),
                           "place": 0.5, "pick": 0.6, "reach": 0.9}]}
    sel.update(over)
    path.write_text(json.dumps(sel))
    return str(path)


def test_an_earlier_score_of_the_same_bytes_split_seed_and_trials_is_reused(tmp_path):
    report = touch(tmp_path / "r.val.json")
    sel = selection(tmp_path / "selection.json", report)
    got = select_checkpoint.earlier_scores([sel], "goal2cube2-pick", 200, 7, 0.0)
    assert got["ab" * 32]["report"] == report
    assert got["ab" * 32]["reused_from"] == os.path.abspath(sel)


@pytest.mark.parametrize("over", [{"trials": 60}, {"seed": 8}, {"split": "test"},
                                  {"scenario": "goal2cube2-push"}, {"deadband": 0.03}])
def test_a_score_of_another_split_seed_scenario_trial_count_or_deadband_is_not_reused(tmp_path,
                                                                                      over):
    sel = selection(tmp_path / "selection.json", touch(tmp_path / "r.val.json"), **over)
    assert select_checkpoint.earlier_scores([sel], "goal2cube2-pick", 200, 7, 0.0) == {}


def test_a_score_with_the_same_deadband_is_reused_and_one_from_before_it_ran_without(tmp_path):
    held = selection(tmp_path / "held.json", touch(tmp_path / "h.val.json"), deadband=0.03)
    old = selection(tmp_path / "old.json", touch(tmp_path / "o.val.json"))  # no deadband key
    assert select_checkpoint.earlier_scores([held], "goal2cube2-pick", 200, 7, 0.03)
    assert select_checkpoint.earlier_scores([old], "goal2cube2-pick", 200, 7, 0.0)
    assert select_checkpoint.earlier_scores([old], "goal2cube2-pick", 200, 7, 0.03) == {}


def test_an_entry_without_a_hash_or_without_its_report_is_not_reused(tmp_path):
    sel = selection(tmp_path / "a.json", tmp_path / "gone.val.json")  # report missing
    old = json.loads(open(selection(tmp_path / "b.json", touch(tmp_path / "r.val.json"))).read())
    del old["candidates"][0]["sha256"]  # written before hashes were recorded
    (tmp_path / "b.json").write_text(json.dumps(old))
    assert select_checkpoint.earlier_scores([sel, str(tmp_path / "b.json")],
                                            "goal2cube2-pick", 200, 7, 0.0) == {}


def test_an_unreadable_reuse_file_is_named(tmp_path):
    bad = tmp_path / "selection.json"
    bad.write_text("{not json")
    with pytest.raises(SystemExit, match=f"--reuse {bad}: cannot read it"):
        select_checkpoint.earlier_scores([str(bad)], "goal2cube2-pick", 200, 7, 0.0)


def journal(path, **over):
    # The first line of the journal hil_sim eval writes from a run's start (with --jobs too).
    run = {"journal": 1, "model_sha256": "ab" * 32, "scenario": "goal2cube2-push", "split": "val",
           "seed": 7, "steps": 200, "mode": "lockstep", "deadband": 0.03, "config_sha256": "cd" * 32,
           "stop_after_ms": 400}
    run.update(over)
    path.write_text(json.dumps({"run": run}) + "\n" + json.dumps({"trial": {"trial": 0}}) + "\n")


def test_a_stopped_evaluation_of_the_same_bytes_and_settings_is_resumed(tmp_path):
    report = str(tmp_path / "ema_last.val.deadband0.03.json")
    ok = lambda: select_checkpoint.resumable(report, "ab" * 32, "goal2cube2-push", 7, 0.03)  # noqa: E731
    assert not ok()  # no journal: a fresh run
    journal(tmp_path / "ema_last.val.deadband0.03.trials.jsonl")
    assert ok()
    for over in ({"model_sha256": "cd" * 32}, {"seed": 8}, {"deadband": 0.0}, {"split": "test"}):
        journal(tmp_path / "ema_last.val.deadband0.03.trials.jsonl", **over)
        assert not ok(), over
    (tmp_path / "ema_last.val.deadband0.03.trials.jsonl").write_text("not json\n")
    assert not ok()
