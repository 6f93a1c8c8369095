"""The iteration logic of models/scripts/dagger.py, with every subprocess replaced by a fake that
writes what the real step would (the real steps are tested on their own: `hil_sim collect` in
test_collect_e2e.py, training in test_train.py, selection in test_select_checkpoint.py)."""
import importlib.util
import json
import os

import pytest

HERE = os.path.dirname(__file__)
SCRIPT = os.path.join(HERE, "..", "scripts", "dagger.py")
spec = importlib.util.spec_from_file_location("dagger", SCRIPT)
dagger = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dagger)
MODEL = os.path.join(HERE, "..", "..", "tests", "data", "tiny64_geeco-f.onnx")


class FakeSteps:
    """Records the commands; a selection writes selection.json with the next scripted rates."""

    def __init__(self, push_rates):
        self.rates = list(push_rates)
        self.calls = []

    def __call__(self, cmd):
        self.calls.append(cmd)
        if cmd[1].endswith("select_checkpoint.py"):
            run_dir = cmd[cmd.index("--run") + 1]
            os.makedirs(run_dir, exist_ok=True)
            open(os.path.join(run_dir, "candidate.onnx"), "wb").close()
            push = self.rates.pop(0)
            with open(os.path.join(run_dir, "selection.json"), "w") as f:
                json.dump({"selected": {"report": "r.json", "step": 4000, "push": push,
                                        "reach": 1.0}}, f)

    def of(self, word):
        return [c for c in self.calls if word in " ".join(c[:3])]


def args(tmp_path, *extra, steps=200):
    """The CLI arguments, with an expert data folder of `steps`-step episodes to train beside."""
    (tmp_path / "expert").mkdir(exist_ok=True)
    (tmp_path / "expert" / "meta.json").write_text(json.dumps(
        {"format": "geeco-demos", "version": 1, "scenario": "goal2cube2-push", "res": 64,
         "steps": steps, "episodes": []}))
    return ["--model", MODEL, "--scenario", "goal2cube2-push", "--data", str(tmp_path / "expert"),
            "--out", str(tmp_path / "dagger-push"), "--iterations", "3", "--episodes", "5",
            "--beta", "0.7", "0.5", "0.3", *extra]


def test_a_worse_fine_tune_is_not_kept_and_the_kept_policy_drives_the_next_collection(
        tmp_path, monkeypatch):
    fake = FakeSteps([0.50, 0.60, 0.40, 0.70])  # start, iter 1 better, iter 2 worse, iter 3 better
    monkeypatch.setattr(dagger, "run", fake)
    monkeypatch.chdir(tmp_path)
    assert dagger.main(args(tmp_path)) == 0

    out = tmp_path / "dagger-push"
    rec = json.loads((out / "dagger.json").read_text())["iterations"]
    assert [r["iteration"] for r in rec] == [0, 1, 2, 3]
    assert [r["kept"]["push"] for r in rec] == [0.50, 0.60, 0.60, 0.70]
    assert [r["kept_is_candidate"] for r in rec] == [True, True, False, True]
    assert (out / "dagger.png").stat().st_size > 0 and (out / "policy.onnx").exists()

    collects = fake.of("collect")
    assert [c[c.index("--first") + 1] for c in collects] == ["0", "5", "10"]  # new layouts
    assert [c[c.index("--beta") + 1] for c in collects] == ["0.7", "0.5", "0.3"]
    assert {c[c.index("--steps") + 1] for c in collects} == {"200"}  # the expert data's length
    # iteration 3 collects with iteration 1's fine-tune: iteration 2's was worse
    assert collects[2][collects[2].index("--model") + 1] == str(out / "iter1" / "candidate.onnx")
    trains = fake.of("geeco_models.train")
    data = trains[2][trains[2].index("--data") + 1:trains[2].index("--variant")]
    assert data[0] == str(tmp_path / "expert") and len(data) == 4  # expert + every collection
    assert trains[0][trains[0].index("--init-from") + 1] == os.path.abspath(MODEL)


def test_a_restart_repeats_no_finished_selection(tmp_path, monkeypatch):
    fake = FakeSteps([0.5, 0.6, 0.4, 0.7])
    monkeypatch.setattr(dagger, "run", fake)
    dagger.main(args(tmp_path))
    again = FakeSteps([])  # any selection would pop from an empty list
    monkeypatch.setattr(dagger, "run", again)
    dagger.main(args(tmp_path))
    assert not again.of("select_checkpoint") and len(again.of("collect")) == 3


def test_betas_must_be_one_or_one_per_iteration():
    assert dagger.betas_for([0.7], 3) == [0.7, 0.7, 0.7]
    with pytest.raises(SystemExit, match="2 betas for 3 iterations"):
        dagger.betas_for([0.7, 0.5], 3)
    with pytest.raises(SystemExit, match=r"beta must lie in \[0, 1\]"):
        dagger.betas_for([1.5], 2)


def test_expert_data_of_mixed_episode_lengths_is_refused_before_anything_runs(
        tmp_path, monkeypatch):
    fake = FakeSteps([0.5])
    monkeypatch.setattr(dagger, "run", fake)
    cli = args(tmp_path)
    other = tmp_path / "expert100"
    other.mkdir()
    (other / "meta.json").write_text(json.dumps(
        {"format": "geeco-demos", "version": 1, "scenario": "goal2cube2-push", "res": 64,
         "steps": 100, "episodes": []}))
    cli.insert(cli.index("--out"), str(other))
    with pytest.raises(SystemExit, match="dagger: --data: .*only folders recorded alike"):
        dagger.main(cli)
    assert fake.calls == []


def test_expert_data_without_an_episode_length_is_refused_by_name(tmp_path, monkeypatch):
    monkeypatch.setattr(dagger, "run", FakeSteps([0.5]))
    cli = args(tmp_path, steps=None)
    with pytest.raises(SystemExit, match=r"expert/meta.json: steps is None, expected the episode"):
        dagger.main(cli)
