import json
import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from geeco_models import synth  # noqa: E402

torch.set_num_threads(2)

REPO_TESTS_DATA = os.path.join(os.path.dirname(__file__), "..", "..", "tests", "data")


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory):
    """16 episodes of 20 steps at 16 px (8 train, 4 val, 4 test) in the recorder's format, plus
    three broken episodes in the train split: wrong sha256, truncated file, missing file."""
    root = str(tmp_path_factory.mktemp("demos"))
    meta = synth.write_dataset(root, n_episodes=16, res=16, steps=20, seed=3)
    eps = meta["episodes"]
    n = len(eps)
    broken = []
    for j, kind in enumerate(("sha", "truncated", "missing")):
        src = eps[j]
        rel = f"episodes/ep_{n + j:06d}.safetensors"
        with open(os.path.join(root, src["file"]), "rb") as f:
            raw = bytearray(f.read())
        entry = dict(src, index=n + j, file=rel, split="train")
        if kind == "sha":
            raw[-5] ^= 0xFF  # same size, one flipped byte
        elif kind == "truncated":
            raw = raw[: len(raw) // 2]
        if kind != "missing":
            with open(os.path.join(root, rel), "wb") as f:
                f.write(raw)
        eps.append(entry)
        broken.append(n + j)
    meta["broken"] = broken
    with open(os.path.join(root, "meta.json"), "w") as f:
        json.dump(meta, f)
    return root
