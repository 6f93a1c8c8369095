"""Charts of training runs, drawn with matplotlib (headless Agg backend).

    python -m geeco_models.plots --run RUN_DIR --out training.png [--title TEXT]

The training curve reads the run's ``metrics.jsonl`` (one JSON record per logged step, plus a
``val`` record at each validation): training loss per logged step, its running median to read
the trend through the noise of small batches, and the validation action loss at each
validation (with ``train --ema``, that of the weights' moving average too), against the
gradient step; the learning rate on a second axis. The DAgger curve
(``dagger_curve``, drawn by ``models/scripts/dagger.py``) is validation success against iteration.
The stage curve (``--stages JSON``) is closed-loop success against the stage of a warm-start
chain, one line per evaluation (validation, test), each point with its 95 % Wilson interval.
The wall-time comparison (``--compare RUN ...``) puts several runs' validation action loss on
one axis of training minutes, for runs whose steps cost differently (64 against 128 px).

    python -m geeco_models.plots --compare RUN_A RUN_B --out compare.png [--title TEXT]
    python -m geeco_models.plots --stages models/reports/CHAIN.json --out stages.png
"""

from __future__ import annotations

import argparse
import json
import os

import matplotlib

matplotlib.use("Agg")  # no display on a training machine
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def read_metrics(run: str) -> tuple[list[dict], list[dict]]:
    """(training records, validation records) of ``run/metrics.jsonl``."""
    path = os.path.join(run, "metrics.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no metrics.jsonl in the run folder")
    train, val = [], []
    with open(path) as f:
        for n, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not a JSON record: {e}") from e
            if "val" in rec:
                val.append(rec["val"])
            elif "loss" in rec:
                train.append(rec)
    if not train:
        raise ValueError(f"{path}: no training records")
    return train, val


def running_median(x: np.ndarray, window: int) -> np.ndarray:
    if len(x) < window:
        return x
    pad = window // 2
    xp = np.pad(x, pad, mode="edge")
    return np.array([np.median(xp[i:i + window]) for i in range(len(x))])


def training_curve(run: str, out: str, title: str | None = None) -> str:
    """Draws the run's training curve into ``out`` (PNG); returns ``out``."""
    train, val = read_metrics(run)
    steps = np.array([r["step"] for r in train])
    loss = np.array([r["loss"] for r in train])
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100, layout="constrained")
    ax.plot(steps, loss, color="#9ecae1", lw=0.6, label="training loss (logged steps)")
    ax.plot(steps, running_median(loss, 25), color="#08519c", lw=1.6,
            label="training loss, running median of 25")
    if val:
        ax.plot([v["step"] for v in val], [v["action"] for v in val], "o-", color="#d94801",
                lw=1.6, ms=5, label="validation action loss (MSE dee + CE grip)")
        ema = [v for v in val if "ema_action" in v]  # train --ema: the moving average's too
        if ema:
            ax.plot([v["step"] for v in ema], [v["ema_action"] for v in ema], "s--",
                    color="#6a51a3", lw=1.4, ms=4, label="the same, moving average of the weights")
    ax.set_yscale("log")
    ax.set_xlabel("gradient step")
    ax.set_ylabel("loss (log scale)")
    ax.grid(True, which="both", alpha=0.3)
    lr = [r.get("lr") for r in train]
    if all(v is not None for v in lr):
        ax2 = ax.twinx()
        ax2.plot(steps, lr, color="#636363", lw=1, ls="--", label="learning rate")
        ax2.set_ylabel("learning rate")
        ax2.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        handles, labels = lines[0] + lines2[0], lines[1] + lines2[1]
    else:
        handles, labels = ax.get_legend_handles_labels()
    # Below the axes, so no label ever covers a curve.
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    ax.set_title(title or os.path.basename(os.path.abspath(run)))
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def cumulative_wall_s(train: list[dict]) -> np.ndarray:
    """Training seconds at each record. train.py logs the run's total; runs logged before it
    did restart ``wall_s`` at each resume, and get the earlier invocations' totals added."""
    out, offset, prev = [], 0.0, 0.0
    for r in train:
        w = float(r.get("wall_s", 0.0))
        if w < prev:  # a resumed invocation starts its clock again
            offset += prev
        prev = w
        out.append(offset + w)
    return np.array(out)


def wall_time_comparison(runs: list[str], out: str, title: str | None = None) -> str:
    """Each run's validation action loss against its training minutes, on one chart; returns
    ``out``. A validation record is placed at the wall time of the last training record at or
    before its step."""
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100, layout="constrained")
    for run in runs:
        train, val = read_metrics(run)
        if not val:
            raise ValueError(f"{run}/metrics.jsonl: no validation records to compare")
        steps = np.array([r["step"] for r in train])
        minutes = cumulative_wall_s(train) / 60
        at = np.clip(np.searchsorted(steps, [v["step"] for v in val], side="right") - 1, 0, None)
        ax.plot(minutes[at], [v["action"] for v in val], "o-", lw=1.6, ms=4,
                label=f"{os.path.basename(os.path.abspath(run))} (to step {steps[-1]})")
    ax.set_yscale("log")
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("validation action loss (log scale)")
    ax.grid(True, which="both", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    ax.set_title(title or "validation action loss against training time")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def wilson95(k: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of k successes in n trials, as fractions."""
    z = 1.959964
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def stage_curve(chain: dict, out: str) -> str:
    """Success against stage of a warm-start chain (``chain``: ``title``, ``metric`` and
    ``stages``, each with ``stage`` and per series ``[successes, trials]``; ``xlabel`` if the
    points are something else, say the steps of one run); returns ``out``."""
    stages = chain["stages"]
    names = list(dict.fromkeys(n for st in stages for n in st["series"]))
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100, layout="constrained")
    for i, (name, colour) in enumerate(zip(names, ("#d94801", "#08519c", "#41ab5d", "#756bb1"))):
        pts = [(st["stage"], *st["series"][name]) for st in stages if name in st["series"]]
        x = np.array([p[0] for p in pts]) + 0.06 * (i - (len(names) - 1) / 2)  # side by side
        rate = np.array([100 * k / n for _, k, n in pts])
        lo, hi = np.array([[100 * v for v in wilson95(k, n)] for _, k, n in pts]).T
        ax.errorbar(x, rate, yerr=[rate - lo, hi - rate], fmt="o-", color=colour, lw=1.6, ms=5,
                    capsize=3, label=name)
        for xi, ri, (_, _, n) in zip(x, rate, pts):
            ax.annotate(f"{n}", (xi, ri), textcoords="offset points", xytext=(6, -10),
                        fontsize=7, color=colour)
    ax.set_xticks([st["stage"] for st in stages])
    ax.set_xlabel(chain.get("xlabel", "stage of the warm-start chain")
                  + " (numbers beside the points: trials)")
    ax.set_ylabel(f"{chain['metric']} success (%), 95 % Wilson interval")
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(names), fontsize=8,
               frameon=False)
    ax.set_title(chain["title"])
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def dagger_curve(records: list[dict], metrics: tuple[str, ...], out: str, title: str) -> str:
    """Validation success against DAgger iteration (``models/scripts/dagger.py``'s records):
    per metric, the policy kept after each iteration as a line and each iteration's fine-tune as
    an open marker (iteration 0 is the starting model); returns ``out``."""
    its = [r["iteration"] for r in records]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=100, layout="constrained")
    for metric, colour in zip(metrics, ("#d94801", "#08519c", "#41ab5d")):
        ax.plot(its, [100 * r["kept"][metric] for r in records], "o-", color=colour, lw=1.8,
                label=f"{metric}, kept policy")
        ax.plot(its[1:], [100 * r["candidate"][metric] for r in records[1:]], "s", color=colour,
                mfc="none", ms=8, label=f"{metric}, that iteration's fine-tune")
    ax.set_xticks(its, [str(i) if r["beta"] is None else f"{i}\nbeta {r['beta']:g}"
                        for i, r in zip(its, records)])
    ax.set_xlabel("DAgger iteration (0: the starting model)")
    ax.set_ylabel("validation success (%)")
    ax.set_ylim(0, 100)
    ax.margins(x=0.08)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8, frameon=False)
    ax.set_title(title)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m geeco_models.plots", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--run", help="training run folder (metrics.jsonl)")
    which.add_argument("--compare", nargs="+", metavar="RUN",
                       help="runs whose validation loss to draw against training minutes")
    which.add_argument("--stages", metavar="JSON",
                       help="a warm-start chain's success per stage (see stage_curve)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--title")
    a = p.parse_args(argv)
    try:
        if a.compare:
            print(wall_time_comparison(a.compare, a.out, a.title))
        elif a.stages:
            with open(a.stages) as f:
                print(stage_curve(json.load(f), a.out))
        else:
            print(training_curve(a.run, a.out, a.title))
    except (OSError, ValueError) as e:
        raise SystemExit(str(e)) from e
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
