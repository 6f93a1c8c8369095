"""Paired comparison of two closed-loop evaluations on the same tasks.

    .venv/bin/python models/scripts/compare_reports.py A.json B.json [--first N] [--from-trial M] [--json OUT]

Two ``hil_sim eval`` reports of the same scenario, split and seed hold the same tasks trial
for trial; comparing them task by task says more than their two rates do. Per metric: the
tasks only A succeeds on, only B, and McNemar's test on those discordant pairs (chi-squared
without continuity correction, and the exact two-sided binomial p, which holds for few pairs
too). Reports of different tasks are refused: a paired test of unpaired trials means nothing.
Only trials both reports finished are paired, by trial number: an interrupted run's report holds
the trial it was stopped in, marked ``aborted``, whose result is not an outcome. ``--first N``
compares the first N such trials (a 1000-trial report against a 200-trial one); ``--from-trial M``
leaves out trials numbered below M: the tasks a model was selected on, whose score is the best of
its candidates' and so optimistic (a model chosen on the 200 validation tasks, compared on 1000).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import sys

# Where each metric of a report lies in an episode's result: the goal reached is "push" for
# pushing and "place" for pick-and-place.
RESULT_KEY = {"reach": "reach", "pick": "pick", "push": "goal", "place": "goal"}


def load(path: str) -> dict:
    """An eval report, plain or gzipped (``.json.gz``: how models/reports keeps long reports of
    models that did not ship)."""
    try:
        with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
            report = json.load(f)
    except (OSError, EOFError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable eval report: {e}") from e
    if not isinstance(report.get("episodes"), list) or "metrics" not in report:
        raise ValueError(f"{path}: no 'episodes' list and 'metrics': not a hil_sim eval report")
    return report


def task_id(ep: dict) -> tuple:
    return ep["trial"], ep["dataset_index"], ep["seed"], ep["task"]["object"], ep["task"]["goal"]


def binomial_two_sided_p(k: int, n: int) -> float:
    """P(X <= min(k, n-k)) * 2 for X ~ Binomial(n, 1/2), capped at 1."""
    if n == 0:
        return 1.0
    m = min(k, n - k)
    tail = sum(math.comb(n, i) for i in range(m + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def compare(a: dict, b: dict, first: int | None = None, from_trial: int = 0) -> dict:
    """Per metric: successes of each, discordant counts and McNemar statistics."""
    for key in ("scenario", "split", "seed", "steps"):
        if a.get(key) != b.get(key):
            raise ValueError(f"the reports differ in {key}: {a.get(key)!r} against {b.get(key)!r}")
    done_a = {e["trial"]: e for e in a["episodes"] if not e.get("aborted")}
    done_b = {e["trial"]: e for e in b["episodes"] if not e.get("aborted")}
    trials = sorted(t for t in done_a.keys() & done_b.keys() if t >= from_trial)
    n = len(trials) if first is None else first
    if n > len(trials) or n == 0:
        raise ValueError(f"--first {n}: the reports hold {len(done_a)} and {len(done_b)} finished "
                         f"trials, {len(trials)} of them in both")
    ea, eb = [done_a[t] for t in trials[:n]], [done_b[t] for t in trials[:n]]
    for x, y in zip(ea, eb):
        if task_id(x) != task_id(y):
            raise ValueError(f"trial {x['trial']} is another task in each report "
                             f"({task_id(x)} against {task_id(y)}): not paired")
    out = {"trials": n, "metrics": {}}
    for metric in a["metrics"]:
        key = RESULT_KEY.get(metric)
        if key is None or metric not in b["metrics"]:
            continue
        sa = [bool(e["result"][key]) for e in ea]
        sb = [bool(e["result"][key]) for e in eb]
        only_a = sum(x and not y for x, y in zip(sa, sb))
        only_b = sum(y and not x for x, y in zip(sa, sb))
        d = only_a + only_b
        out["metrics"][metric] = {
            "a": sum(sa), "b": sum(sb), "only_a": only_a, "only_b": only_b,
            "chi2": (only_a - only_b) ** 2 / d if d else 0.0,
            "p_exact": binomial_two_sided_p(only_a, d),
        }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="first eval report (JSON)")
    p.add_argument("b", help="second eval report, same scenario, split and seed")
    p.add_argument("--first", type=int, help="compare only the first N trials of each")
    p.add_argument("--from-trial", type=int, default=0, metavar="M",
                   help="leave out trials numbered below M (the tasks a model was selected on)")
    p.add_argument("--json", help="also write the comparison here")
    args = p.parse_args(argv)
    try:
        result = compare(load(args.a), load(args.b), args.first, args.from_trial)
    except ValueError as e:
        print(f"compare_reports: {e}", file=sys.stderr)
        return 2
    since = f" (trials from {args.from_trial})" if args.from_trial else ""
    print(f"{result['trials']} paired trials{since}; A = {args.a}, B = {args.b}")
    print(f"{'metric':<8} {'A':>6} {'B':>6} {'only A':>7} {'only B':>7} {'chi2':>7} {'p exact':>9}")
    for m, r in result["metrics"].items():
        print(f"{m:<8} {r['a']:>6} {r['b']:>6} {r['only_a']:>7} {r['only_b']:>7} "
              f"{r['chi2']:>7.2f} {r['p_exact']:>9.2g}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
