"""The shipped models stay consistent with what the tree says about them: each ONNX in models/
has its card, its reproduction script and its 1000-trial test report, and the card's figures are
that report's; models/ stays within its 64 MB budget. Catches a ship that updated one of them
and not the others."""
import glob
import json
import os
import re

import pytest

MODELS = os.path.join(os.path.dirname(__file__), "..")
SHIPPED = sorted(os.path.basename(p)[:-len(".onnx")] for p in glob.glob(os.path.join(MODELS, "*.onnx")))


def test_there_are_shipped_models():
    assert SHIPPED, "no models/*.onnx"


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_model_has_its_card_script_and_test_report(name):
    for path in (f"{name}.md", f"reproduce/{name}.sh", f"reports/eval_{name}_test1000.json"):
        assert os.path.exists(os.path.join(MODELS, path)), f"models/{path} missing for models/{name}.onnx"


@pytest.mark.parametrize("name", SHIPPED)
def test_the_cards_figures_are_its_test_reports(name):
    report = json.load(open(os.path.join(MODELS, "reports", f"eval_{name}_test1000.json")))
    assert report["complete"] and report["trials"] == 1000 and report["split"] == "test"
    card = open(os.path.join(MODELS, f"{name}.md")).read()
    assert "trials: 1000" in card, f"models/{name}.md is not the 1000-trial table"
    for metric, m in report["metrics"].items():
        found = re.search(rf"value: ([\d.]+)\n\s+name: {metric} success", card)
        assert found, f"models/{name}.md gives no {metric} figure"
        assert float(found.group(1)) == round(100 * m["rate"], 1), (
            f"models/{name}.md: {metric} {found.group(1)} %, its test report "
            f"{100 * m['rate']:.1f} %")


def test_models_stay_within_their_budget():
    total = 0
    for folder, dirs, files in os.walk(MODELS):
        dirs[:] = [d for d in dirs if d not in ("__pycache__", ".pytest_cache")
                   and not d.endswith(".egg-info")]  # build and test leftovers, not tracked
        total += sum(os.path.getsize(os.path.join(folder, f)) for f in files)
    assert total < 64 * 2**20, f"models/: {total / 2**20:.1f} MB, the budget is 64 MB"
