"""Closed-loop model selection: the paper's way of choosing a checkpoint.

    .venv/bin/python models/scripts/select_checkpoint.py --run runs/X --scenario goal2cube2-pick \
        --trials 20 --out models/X.onnx [--candidates step_8000.pt best.pt ...]

Each candidate checkpoint of the run (default: every kept ``step_N.pt``, ``best.pt`` and
``last.pt``) is exported to ONNX (RUN/onnx/); a candidate that is already an ``.onnx`` file (say
the model the run was warm-started from, so that it only gets replaced when the validation split
says the new one is better) is taken as it is. Each is run by ``hil_sim eval`` in lockstep on the
*validation* split (never the test split, which is kept for the reported table), and scored by
its task success: place, then pick, then reach for pick-and-place; push, then reach for pushing.
The default candidates leave out the moving averages of ``train --ema`` (``ema_*.pt``): name
them. The winner's ONNX is copied to --out and the scores are written to RUN/selection.json, each
with the SHA-256 of the ONNX it scored. With ``--deadband U`` every candidate runs with the
daemon's deadband U, and the copy at --out carries it as its own (``geeco.deadband``). Lockstep evaluation is deterministic on one host, so
``--reuse`` takes the score of a candidate whose ONNX bytes an earlier selection.json scored on
the same split, seed, scenario and trial count, instead of running it again (say the warm-start
model, scored when the previous stage was selected). A selection stopped in the middle of an
evaluation goes on from its finished trials when run again (``hil_sim eval --resume``, from the
journal the evaluation leaves beside its report). Needs the release binaries (``cargo build --release -p geeco -p hil_sim``).
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "models"))
from geeco_models.export import set_deadband  # noqa: E402
ORDER = {"pick": ("place", "pick", "reach"), "push": ("push", "reach")}


def candidates(run: str, names: list[str] | None) -> list[tuple[str, str]]:
    """(path, name) of each candidate. A name is looked up in the run folder first, else taken as
    a path (the base .onnx, or a checkpoint of a sibling run resumed from the same one). A file
    outside the run folder is named after its folder too, so that a sibling's ``step_24000.pt``
    does not overwrite this run's export or report."""
    if names:
        paths = [os.path.join(run, n) if os.path.exists(os.path.join(run, n)) else os.path.abspath(n)
                 for n in names]
    else:
        steps = sorted(glob.glob(os.path.join(run, "step_*.pt")),
                       key=lambda p: int(re.findall(r"\d+", os.path.basename(p))[0]))
        paths = steps + [os.path.join(run, f) for f in ("best.pt", "last.pt")]
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        sys.exit(f"select_checkpoint: no such checkpoint: {', '.join(missing)}")
    out = []
    for path in paths:
        name = os.path.splitext(os.path.basename(path))[0]
        folder = os.path.dirname(path)
        if os.path.abspath(folder) != os.path.abspath(run):
            name = f"{os.path.basename(folder)}.{name}"
        out.append((path, name))
    return out


def same_weights_key(path: str, ck: dict) -> tuple:
    """Candidates with equal keys hold the same weights and are scored once: best.pt and
    last.pt are often a kept step_N.pt of their run again. A moving average of the weights
    (``train --ema``: ema_*.pt, with "ema" set) is not the raw weights of its step."""
    return os.path.dirname(path), ck.get("step"), ck.get("ema", 0.0)


def skill_of(scenario: str) -> str:
    return "push" if scenario.endswith("push") else "pick"


def rank(rates: dict, skill: str) -> tuple:
    """Selection key of the rates ``{metric: rate}``: place, then pick, then reach (pushing:
    push, then reach)."""
    return tuple(rates[m] for m in ORDER[skill])


def sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def earlier_scores(selections: list[str], scenario: str, trials: int, seed: int,
                   deadband: float) -> dict:
    """``{sha256: candidate entry}`` of the earlier selection files that scored ``scenario`` on
    the validation split with the same seed, trial count and daemon deadband (files from before
    the deadband ran without one); entries without a hash (written before the hash was
    recorded) cannot be matched and are left out."""
    found = {}
    for path in selections:
        try:
            sel = json.load(open(path))
        except (OSError, json.JSONDecodeError) as e:
            sys.exit(f"select_checkpoint: --reuse {path}: cannot read it: {e}")
        if (sel.get("scenario"), sel.get("split"), sel.get("trials"), sel.get("seed"),
                sel.get("deadband", 0.0)) != (scenario, "val", trials, seed, deadband):
            print(f"select_checkpoint: --reuse {path}: scored {sel.get('scenario')} on "
                  f"{sel.get('trials')} {sel.get('split')} trials of seed {sel.get('seed')} with "
                  f"deadband {sel.get('deadband', 0.0)}, not {scenario} on {trials} val trials "
                  f"of seed {seed} with deadband {deadband}: not reused", flush=True)
            continue
        for c in sel.get("candidates", []):
            if c.get("sha256") and os.path.exists(c.get("report", "")):
                found[c["sha256"]] = {**c, "reused_from": os.path.abspath(path)}
    return found


def resumable(report: str, digest: str, scenario: str, seed: int, deadband: float) -> bool:
    """Whether a stopped evaluation of these ONNX bytes, with these settings, left a journal
    beside ``report`` for ``hil_sim eval --resume`` to go on from (its first line names the run;
    hil_sim checks the rest again and refuses another run's)."""
    path = os.path.splitext(report)[0] + ".trials.jsonl"
    try:
        with open(path) as f:
            run = json.loads(f.readline())["run"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return (run.get("model_sha256"), run.get("scenario"), run.get("split"), run.get("seed"),
            run.get("deadband")) == (digest, scenario, "val", seed, deadband)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="training run folder")
    p.add_argument("--scenario", required=True)
    p.add_argument("--trials", type=int, default=20, help="validation trials per candidate")
    p.add_argument("--seed", type=int, default=7, help="the dataset's recording seed")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--out", required=True, help="where the selected ONNX goes")
    p.add_argument("--candidates", nargs="*", help="checkpoint files (default: all kept ones)")
    p.add_argument("--deadband", type=float, default=0.0,
                   help="the daemon's deadband for every candidate (hil_sim eval --deadband); "
                        "0 = off")
    p.add_argument("--reuse", nargs="*", default=[], metavar="SELECTION_JSON",
                   help="earlier selection.json files whose scores of the same ONNX bytes (same "
                        "scenario, val split, seed, trials) are taken instead of re-running them")
    a = p.parse_args()
    skill = skill_of(a.scenario)
    a.run, a.out = os.path.abspath(a.run), os.path.abspath(a.out)  # the export runs in models/
    hil_sim = os.path.join(ROOT, "target", "release", "hil_sim")
    if not os.path.exists(hil_sim):
        sys.exit(f"select_checkpoint: {hil_sim} missing; run cargo build --release -p geeco -p hil_sim")
    onnx_dir = os.path.join(a.run, "onnx")
    os.makedirs(onnx_dir, exist_ok=True)
    import torch

    reusable = earlier_scores(a.reuse, a.scenario, a.trials, a.seed, a.deadband)
    results, seen = [], set()
    for ck, name in candidates(a.run, a.candidates):
        if ck.endswith(".onnx"):
            onnx = ck
        else:
            key = same_weights_key(ck, torch.load(ck, map_location="cpu", weights_only=False))
            if key in seen:
                continue
            seen.add(key)
            onnx = os.path.join(onnx_dir, f"{name}.onnx")
            done = subprocess.run([sys.executable, "-m", "geeco_models.export", "--ckpt", ck,
                                   "--out", onnx], cwd=os.path.join(ROOT, "models"),
                                  capture_output=True, text=True)
            if done.returncode != 0:
                sys.exit(f"select_checkpoint: exporting {ck} failed:\n{done.stderr[-2000:]}")
        digest = sha256(onnx)
        if digest in reusable:
            report = reusable[digest]["report"]
            reused = {"reused_from": reusable[digest]["reused_from"]}
        else:
            held = f".deadband{a.deadband:g}" if a.deadband else ""
            report = os.path.join(a.run, "onnx", f"{name}.val{held}.json")
            # A selection stopped mid-evaluation goes on from the trials it had finished.
            resume = ["--resume"] if resumable(report, digest, a.scenario, a.seed, a.deadband) else []
            subprocess.run([hil_sim, "eval", "--model", onnx, "--scenario", a.scenario,
                            "--trials", str(a.trials), "--mode", "lockstep", "--split", "val",
                            "--seed", str(a.seed), "--jobs", str(a.jobs), "--deadband",
                            str(a.deadband), "--report", report, *resume],
                           check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
            reused = {}
        r = json.load(open(report))
        if not r.get("complete"):
            sys.exit(f"select_checkpoint: the evaluation of {ck} did not complete: {r.get('failure')}")
        rates = {m: r["metrics"][m]["rate"] for m in ORDER[skill]}
        # A report resumed wholly from a journal whose daemons were killed has no model metadata.
        step = int((r.get("model") or {}).get("train_steps", -1))
        results.append({"checkpoint": ck, "step": step, "onnx": onnx, "sha256": digest,
                        "report": report, **rates, **reused})
        print(f"{name:>12} (step {step:>6}): " + ", ".join(
            f"{m} {100 * v:5.1f} %" for m, v in rates.items())
              + (f" (scored in {reused['reused_from']})" if reused else ""), flush=True)
    # best score; among equals the later step (more training, same validation success)
    best = max(results, key=lambda x: (rank(x, skill), x["step"]))
    shutil.copyfile(best["onnx"], a.out)
    # The selected model carries the deadband it was scored with, so the daemon applies it.
    set_deadband(a.out, a.deadband)
    sel = {"scenario": a.scenario, "split": "val", "trials": a.trials, "seed": a.seed,
           "deadband": a.deadband, "order": list(ORDER[skill]), "candidates": results, "selected": best}
    with open(os.path.join(a.run, "selection.json"), "w") as f:
        json.dump(sel, f, indent=2)
    print(f"selected {best['checkpoint']} (step {best['step']}) -> {a.out}")


if __name__ == "__main__":
    main()
