"""DAgger iterations (Ross, Gordon & Bagnell 2011): collect -> aggregate -> fine-tune -> select.

    .venv/bin/python models/scripts/dagger.py --model models/geeco-d_goal2cube2-pick_64.onnx \\
        --scenario goal2cube2-pick --data data/goal2cube2-pick-64-dart3k --out runs/dagger-d-pick \\
        --iterations 3 --episodes 400 --beta 0.7 0.5 0.3 --steps 4000 --lr 2e-5 --lr-final 2e-6

Iteration 0 scores the starting model on the validation split. Iteration i then

1. runs the policy kept after iteration i-1 through the real daemon (``hil_sim collect``) on
   --episodes training layouts that no earlier iteration visited, as long as the expert data's
   episodes, executing the expert's command with probability beta_i per step, every visited
   state labelled by the relabelling expert;
2. fine-tunes from that policy on the expert data (--data) plus everything collected so far;
3. scores the fine-tune on the validation split (``select_checkpoint.py``, lockstep) and keeps the
   better of it and the previous policy, so a worse iteration never drives the next collection.

OUT/dagger.json holds, per iteration, the data and the candidate's and the kept policy's
validation rates; OUT/dagger.png plots them against the iteration; OUT/policy.onnx is the last
kept policy. Collected data goes to data/<OUT's name>-iter<i>. Every step resumes: a collection
continues, a fine-tune continues from its last.pt, a finished selection is not run again, so the
command can be started again after a stop. Needs the release binaries
(``cargo build --release -p geeco -p hil_sim``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from select_checkpoint import ORDER, ROOT, rank, skill_of  # noqa: E402 - a sibling script

PY = sys.executable


def run(cmd: list[str]) -> None:
    """One step of the loop; its output goes to this script's own log."""
    print("+ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def model_meta(path: str) -> dict:
    """The ONNX export's geeco.* metadata (variant, res, lambda)."""
    import onnx

    model = onnx.load(path, load_external_data=False)
    meta = {p.key: p.value for p in model.metadata_props}
    if "geeco.variant" not in meta:
        sys.exit(f"dagger: {path} has no geeco.variant metadata; expected a geeco_models export")
    return meta


def episode_steps(data: list[str]) -> int:
    """The expert data's episode length: the collected episodes must have it to train beside
    them (the loader refuses folders of different lengths)."""
    from geeco_models.data import load_metas

    try:
        return load_metas(data)[0]["steps"]  # load_meta has checked it is a length
    except (OSError, ValueError) as e:
        sys.exit(f"dagger: --data: {e}")


def betas_for(betas: list[float], iterations: int) -> list[float]:
    """One beta per iteration: a single value for all, or exactly one each."""
    if any(not 0.0 <= b <= 1.0 for b in betas):
        sys.exit(f"dagger: beta must lie in [0, 1], got {betas}")
    if len(betas) == 1:
        return betas * iterations
    if len(betas) != iterations:
        sys.exit(f"dagger: {len(betas)} betas for {iterations} iterations; give one, or one each")
    return betas


def select(run_dir: str, scenario: str, candidate: str, a: argparse.Namespace) -> dict:
    """The candidate's validation rates, from select_checkpoint.py (run once, then read back)."""
    sel = os.path.join(run_dir, "selection.json")
    if not os.path.exists(sel):
        run([PY, os.path.join(ROOT, "models", "scripts", "select_checkpoint.py"),
             "--run", run_dir, "--scenario", scenario, "--trials", str(a.val_trials),
             "--jobs", str(a.jobs), "--seed", str(a.seed),
             "--out", os.path.join(run_dir, "candidate.onnx"), "--candidates", candidate])
    with open(sel) as f:
        chosen = json.load(f)["selected"]
    return {"onnx": os.path.join(run_dir, "candidate.onnx"), "report": chosen["report"],
            "step": chosen["step"], **{m: chosen[m] for m in ORDER[skill_of(scenario)]}}


def iterate(a: argparse.Namespace) -> list[dict]:
    """Runs (or resumes) every iteration; returns the records written to OUT/dagger.json."""
    skill = skill_of(a.scenario)
    meta = model_meta(a.model)
    betas = betas_for(a.beta, a.iterations)
    steps = episode_steps(a.data)
    name = os.path.basename(os.path.abspath(a.out))
    os.makedirs(a.out, exist_ok=True)

    start = select(os.path.join(a.out, "iter0"), a.scenario, os.path.abspath(a.model), a)
    kept = {**start, "onnx": os.path.abspath(a.model)}
    records = [{"iteration": 0, "beta": None, "collected": [], "candidate": start, "kept": kept,
                "kept_is_candidate": True}]
    collected: list[str] = []
    for i in range(1, a.iterations + 1):
        data = os.path.join(ROOT, "data", f"{name}-iter{i}")
        run([os.path.join(ROOT, "target", "release", "hil_sim"), "collect",
             "--model", kept["onnx"], "--res", meta["geeco.res"],
             "--view", meta.get("geeco.view", "paper"), "--scenario", a.scenario,
             "--episodes", str(a.episodes), "--first", str((i - 1) * a.episodes),
             "--seed", str(a.seed), "--beta", str(betas[i - 1]), "--steps", str(steps),
             "--out", data])
        collected.append(data)
        run_dir = os.path.join(a.out, f"iter{i}")
        run([PY, "-m", "geeco_models.train", "--data", *a.data, *collected,
             "--variant", meta["geeco.variant"], "--res", meta["geeco.res"],
             "--lambda", meta.get("geeco.lambda", "1"), "--steps", str(a.steps),
             "--lr", str(a.lr), "--lr-decay-from", str(a.steps // 2), "--lr-final", str(a.lr_final),
             "--amp", a.amp, "--threads", str(a.threads), "--val-every", str(a.steps // 2),
             "--init-from", kept["onnx"], "--out", run_dir, "--resume", "--no-progress"])
        cand = select(run_dir, a.scenario, "last.pt", a)
        better = rank(cand, skill) > rank(kept, skill)
        if better:
            kept = cand
        records.append({"iteration": i, "beta": betas[i - 1], "collected": list(collected),
                        "candidate": cand, "kept": kept, "kept_is_candidate": better})
        write(a, skill, records)
    write(a, skill, records)
    shutil.copyfile(kept["onnx"], os.path.join(a.out, "policy.onnx"))
    return records


def write(a: argparse.Namespace, skill: str, records: list[dict]) -> None:
    from geeco_models.plots import dagger_curve

    with open(os.path.join(a.out, "dagger.json"), "w") as f:
        json.dump({"scenario": a.scenario, "model": os.path.abspath(a.model),
                   "val_trials": a.val_trials, "order": list(ORDER[skill]),
                   "iterations": records}, f, indent=2)
    dagger_curve(records, ORDER[skill], os.path.join(a.out, "dagger.png"),
                 f"DAgger on {a.scenario}: validation success ({a.val_trials} trials)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="the ONNX policy to start from")
    p.add_argument("--scenario", required=True)
    p.add_argument("--data", nargs="+", required=True, help="the expert datasets it was trained on")
    p.add_argument("--out", required=True, help="folder of the iterations' runs")
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--episodes", type=int, default=400, help="collected episodes per iteration")
    p.add_argument("--beta", type=float, nargs="+", default=[0.7],
                   help="expert-execution probability: one for all iterations, or one each")
    p.add_argument("--seed", type=int, default=7, help="the expert dataset's recording seed")
    p.add_argument("--steps", type=int, default=4000, help="fine-tune steps per iteration (the collected episodes are as long as --data's)")
    p.add_argument("--lr", type=float, default=2e-5, help="decays linearly from steps/2 on")
    p.add_argument("--lr-final", type=float, default=2e-6)
    p.add_argument("--amp", default="bf16", choices=("off", "bf16"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--val-trials", type=int, default=60)
    p.add_argument("--jobs", type=int, default=1, help="parallel evaluation jobs")
    a = p.parse_args(argv)
    if a.iterations < 1 or a.episodes < 1 or a.steps < 2:
        sys.exit("dagger: --iterations and --episodes must be >= 1, --steps >= 2")
    a.out = os.path.abspath(a.out)
    a.data = [os.path.abspath(d) for d in a.data]
    records = iterate(a)
    for r in records:
        k = r["kept"]
        print(f"iteration {r['iteration']}: kept " + ", ".join(
            f"{m} {100 * k[m]:.1f} %" for m in ORDER[skill_of(a.scenario)]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
