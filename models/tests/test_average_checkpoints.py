"""models/scripts/average_checkpoints.py: the mean of the weights, same network only."""
import importlib.util
import os

import pytest
import torch

from geeco_models.export import load_checkpoint
from geeco_models.nets import build

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "scripts", "average_checkpoints.py")
spec = importlib.util.spec_from_file_location("average_checkpoints", SCRIPT)
average_checkpoints = importlib.util.module_from_spec(spec)
spec.loader.exec_module(average_checkpoints)

TINY = dict(variant="geeco-f", res=16, width=1 / 16, hidden=8)


def save(path, net, step):
    torch.save({"model": net.state_dict(), "net": net.cfg.to_dict(), "config": {"lam": 1.0},
                "step": step}, path)
    return str(path)


def test_the_average_is_the_mean_of_each_weight_and_loads_as_a_checkpoint(tmp_path):
    torch.manual_seed(0)
    a, b = build(**TINY), build(**TINY)
    pa, pb = save(tmp_path / "a.pt", a, 100), save(tmp_path / "b.pt", b, 300)
    ck = average_checkpoints.average([pa, pb])
    for k, w in ck["model"].items():
        assert torch.allclose(w, (a.state_dict()[k] + b.state_dict()[k]) / 2, atol=1e-7), k
    assert ck["step"] == 300 and [p["step"] for p in ck["averaged_from"]] == [100, 300]
    torch.save(ck, tmp_path / "soup.pt")
    net, _, _ = load_checkpoint(str(tmp_path / "soup.pt"))  # what select_checkpoint exports
    assert all(torch.equal(net.state_dict()[k], w) for k, w in ck["model"].items())


def test_different_networks_are_refused_with_both_configurations(tmp_path):
    pa = save(tmp_path / "a.pt", build(**TINY), 1)
    pb = save(tmp_path / "b.pt", build(**{**TINY, "hidden": 16}), 1)
    with pytest.raises(ValueError, match="b.pt has network .*only the same network averages"):
        average_checkpoints.average([pa, pb])
    with pytest.raises(ValueError, match="at least two"):
        average_checkpoints.average([pa])
