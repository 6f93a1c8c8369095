"""Candidate naming of models/scripts/select_checkpoint.py (the closed-loop part needs hil_sim and
is exercised by the model cards' commands)."""
import importlib.util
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


def test_a_missing_candidate_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no such checkpoint: .*nope.pt"):
        select_checkpoint.candidates(str(tmp_path), [str(tmp_path / "nope.pt")])
