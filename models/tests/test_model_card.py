"""models/scripts/model_card.py: Hugging Face metadata that parses back with the measured rates,
and the training curve drawn from a run's metrics.jsonl."""
import importlib.util
import json
import os
import subprocess
import sys

import pytest
from huggingface_hub import ModelCard

from geeco_models import plots

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")
SCRIPT = os.path.join(ROOT, "models", "scripts", "model_card.py")
ONNX = os.path.join(ROOT, "tests", "data", "tiny_geeco-f.onnx")


def eval_report(path, scenario="goal2cube2-push"):
    r = {"scenario": scenario, "trials": 200, "mode": "lockstep", "split": "test", "seed": 7,
         "steps": 200, "metrics": {"reach": {"rate": 0.99, "half_width": 0.01},
                                   "push": {"rate": 0.625, "half_width": 0.07}}}
    path.write_text(json.dumps(r))
    return str(path)


def test_metadata_only_keeps_the_text_and_carries_the_measured_rates(tmp_path):
    card = tmp_path / "card.md"
    card.write_text("# tiny\n\nSome measured text.\n")
    for _ in range(2):  # a second run replaces the front matter, it does not stack another
        subprocess.run([sys.executable, SCRIPT, "--onnx", ONNX, "--eval",
                        eval_report(tmp_path / "eval.json"), "--metadata-only", str(card)],
                       check=True, capture_output=True)
    loaded = ModelCard.load(str(card))
    assert loaded.text.strip() == "# tiny\n\nSome measured text."
    assert loaded.data.pipeline_tag == "robotics" and "geeco-f" in loaded.data.tags
    rates = {r.metric_name: r.metric_value for r in loaded.data.eval_results}
    assert rates == {"reach success (%)": 99.0, "push success (%)": 62.5}
    assert all(r.dataset_split == "test" for r in loaded.data.eval_results)
    assert open(card).read().count("model-index:") == 1


def run_with_metrics(tmp_path, **val_extra):
    """A run folder whose metrics.jsonl has 20 logged steps and 2 validations."""
    run = tmp_path / "run"
    run.mkdir()
    with open(run / "metrics.jsonl", "w") as f:
        for step in range(20, 401, 20):
            f.write(json.dumps({"step": step, "loss": 1.0 / step, "lr": 1e-4}) + "\n")
            if step % 200 == 0:
                val = {"step": step, "action": 2.0 / step, **{k: v / step for k, v in val_extra.items()}}
                f.write(json.dumps({"val": val}) + "\n")
    return run


def test_training_curve_is_drawn_from_metrics_jsonl(tmp_path):
    run = run_with_metrics(tmp_path)
    out = plots.training_curve(str(run), str(tmp_path / "curve.png"))
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_the_training_curve_draws_the_moving_average_s_validation_when_there_is_one(tmp_path,
                                                                                   monkeypatch):
    import matplotlib.figure

    run = run_with_metrics(tmp_path, ema_action=1.5)
    labels = []
    legend = matplotlib.figure.Figure.legend
    monkeypatch.setattr(matplotlib.figure.Figure, "legend",
                        lambda fig, h, l, **k: labels.extend(l) or legend(fig, h, l, **k))
    plots.training_curve(str(run), str(tmp_path / "curve.png"))
    assert "the same, moving average of the weights" in labels


def test_wall_time_comparison_counts_the_time_before_a_resume(tmp_path):
    train = [{"wall_s": w} for w in (10.0, 20.0, 5.0, 15.0)]  # resumed after the second
    assert list(plots.cumulative_wall_s(train)) == [10.0, 20.0, 25.0, 35.0]
    runs = []
    for name, s_per_step in (("fast", 1.0), ("slow", 4.0)):
        run = tmp_path / name
        run.mkdir()
        with open(run / "metrics.jsonl", "w") as f:
            for step in range(20, 201, 20):
                f.write(json.dumps({"step": step, "loss": 1.0 / step,
                                    "wall_s": s_per_step * step}) + "\n")
                if step % 100 == 0:
                    f.write(json.dumps({"val": {"step": step, "action": 1.0 / step}}) + "\n")
        runs.append(str(run))
    out = plots.wall_time_comparison(runs, str(tmp_path / "compare.png"))
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "noval").mkdir()
    (tmp_path / "noval" / "metrics.jsonl").write_text(json.dumps({"step": 1, "loss": 1.0}) + "\n")
    with pytest.raises(ValueError, match="no validation records"):
        plots.wall_time_comparison([str(tmp_path / "noval")], str(tmp_path / "x.png"))


def test_a_run_without_metrics_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="metrics.jsonl"):
        plots.read_metrics(str(tmp_path))
    (tmp_path / "metrics.jsonl").write_text("{not json\n")
    with pytest.raises(ValueError, match=r"metrics.jsonl:1"):
        plots.read_metrics(str(tmp_path))


def test_dataset_ids_become_hub_style_ids():
    spec = importlib.util.spec_from_file_location("model_card", SCRIPT)
    model_card = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model_card)
    both = "push-64-dart6k:goal2cube2-push:r64:n6000:ab12+push-64-contact:goal2cube2-push:r64:n3000:cd34"
    assert model_card.hub_datasets(both) == ["geeco/push-64-dart6k", "geeco/push-64-contact"]
    assert model_card.hub_datasets("") == []


def test_a_shipped_checkpoint_before_the_runs_last_is_named(tmp_path):
    spec = importlib.util.spec_from_file_location("model_card", SCRIPT)
    model_card = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model_card)
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text(
        json.dumps({"step": 4000, "loss": 0.1, "wall_s": 1766.1}) + "\n"
        + json.dumps({"step": 8000, "loss": 0.1, "wall_s": 3120.0}) + "\n")
    sel = {"selected": {"checkpoint": str(run / "step_4000.pt"), "step": 4000}}
    text = model_card.shipped_checkpoint_text(str(run), sel, {"step": 8000}, False)
    assert text == "- Shipped checkpoint: step 4000 of this run (the selection below), reached after 1766 s of it."
    # the run's last step, or a checkpoint of another run: nothing to add
    assert model_card.shipped_checkpoint_text(str(run), sel, {"step": 4000}, False) is None
    other = {"selected": {"checkpoint": str(tmp_path / "base.onnx"), "step": 20000}}
    assert model_card.shipped_checkpoint_text(str(run), other, {"step": 8000}, False) is None
    # an averaged export (geeco.ema) at the run's last step is not its raw weights: named too
    avg = {"selected": {"checkpoint": str(run / "ema_last.pt"), "step": 8000}}
    assert model_card.shipped_checkpoint_text(str(run), avg, {"step": 8000}, True) == (
        "- Shipped checkpoint: the moving average of the weights at step 8000 of this run "
        "(the selection below), reached after 3120 s of it.")


def test_stage_curve_draws_each_series_with_its_interval(tmp_path):
    lo, hi = plots.wilson95(137, 200)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (61.8, 74.5)
    chain = {"title": "t", "metric": "push", "stages": [
        {"stage": 1, "series": {"validation": [9, 30], "test": [32, 200]}},
        {"stage": 2, "series": {"validation": [30, 30], "test": [0, 200], "test 1000": [5, 1000]}}]}
    out = plots.stage_curve(chain, str(tmp_path / "stages.png"))
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_stage_curve_takes_another_x_axis_label(tmp_path, monkeypatch):
    import matplotlib.axes

    seen = []
    set_xlabel = matplotlib.axes.Axes.set_xlabel
    monkeypatch.setattr(matplotlib.axes.Axes, "set_xlabel",
                        lambda ax, text, **k: seen.append(text) or set_xlabel(ax, text, **k))
    chain = {"title": "t", "metric": "push", "xlabel": "thousand steps into the run",
             "stages": [{"stage": 0, "series": {"raw": [166, 200]}}]}
    plots.stage_curve(chain, str(tmp_path / "steps.png"))
    assert seen == ["thousand steps into the run (numbers beside the points: trials)"]


def test_the_deadband_a_model_carries_is_told_with_how_its_selection_was_scored():
    spec = importlib.util.spec_from_file_location("model_card", SCRIPT)
    model_card = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(model_card)
    scored = model_card.deadband_text("0.03", {"deadband": 0.03})
    assert "`geeco.deadband = 0.03`" in scored and "`select_checkpoint.py --deadband 0.03`" in scored
    # a selection run without it (older) or with another value is not said to have used it
    for sel in ({}, {"deadband": 0.0}, None):
        assert "scored without it" in model_card.deadband_text("0.03", sel)
    assert "scored with the deadband 0.05" in model_card.deadband_text("0.03", {"deadband": 0.05})
