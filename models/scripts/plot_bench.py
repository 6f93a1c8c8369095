#!/usr/bin/env python3
"""Scaling table and plot from `cargo bench --bench geeco_bench -- --json` output.

    cargo bench --bench geeco_bench -- --json > bench.jsonl
    .venv/bin/python models/scripts/plot_bench.py bench.jsonl [--png docs/img/bench_scaling.png] [--md -]

Reads one JSON object per line (the keys `cargo bench --bench geeco_bench -- --json` prints; other lines are skipped),
writes a PNG with two panels (whole-tick median and inference median against resolution, one
line per variant and engine, onnxruntime's median dashed, the 30 ms deadline budget dotted) and
prints a markdown table (variant, resolution, engine, tick p50 / p99, inference p50, onnxruntime
p50, ratio, GFLOP/s). Medians are plotted because on a shared machine the p99 is set by the
machine's own stalls (see `geeco_bench` (cargo bench)'s stall probe); the table keeps the p99. Needs
matplotlib for the PNG only.
"""

from __future__ import annotations

import argparse
import json
import sys


def load(path):
    rows = []
    with (sys.stdin if path == "-" else open(path)) as f:
        for line in f:
            line = line.strip()
            if not line.startswith("{"):
                continue
            r = json.loads(line)
            if "tick_p50_ms" in r:
                rows.append(r)
    return rows


def table(rows):
    out = ["| variant | res | engine | tick p50 / p99 (ms) | inference p50 (ms) | onnxruntime p50 (ms) "
           "| tract / ort | GFLOP/s |",
           "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in sorted(rows, key=lambda r: (r["variant"], r["res"], r["engine"])):
        ort = "-" if r.get("ort_p50_ms") is None else f"{r['ort_p50_ms']:.1f}"
        ratio = "-" if r.get("ratio") is None else f"{r['ratio']:.2f}"
        gf = "-" if r.get("gflops") is None else f"{r['gflops']:.0f}"
        out.append(f"| {r['variant']} | {r['res']} | {r['engine']} | {r['tick_p50_ms']:.1f} / "
                   f"{r['tick_p99_ms']:.1f} | {r['infer_p50_ms']:.1f} | {ort} | {ratio} | {gf} |")
    return "\n".join(out)


def plot(rows, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants = sorted({r["variant"] for r in rows})
    engines = sorted({r["engine"] for r in rows})
    colours = dict(zip(variants, ["tab:blue", "tab:orange", "tab:green", "tab:red"]))
    styles = dict(zip(engines, ["-o", "-s", "-^", "-v"]))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, key, title in ((axes[0], "tick_p50_ms", "whole tick, median"),
                           (axes[1], "infer_p50_ms", "inference, median")):
        for v in variants:
            for e in engines:
                pts = sorted((r["res"], r[key]) for r in rows if r["variant"] == v and r["engine"] == e)
                if pts:
                    ax.plot(*zip(*pts), styles[e], color=colours[v], label=f"{v} tract {e}")
            ort = {r["res"]: r["ort_p50_ms"] for r in rows
                   if r["variant"] == v and r.get("ort_p50_ms") is not None}
            if ort:
                xs = sorted(ort)
                ax.plot(xs, [ort[x] for x in xs], "--x", color=colours[v], alpha=0.7,
                        label=f"{v} onnxruntime (inference)")
        ax.axhline(30.0, color="grey", linestyle=":", label="30 ms budget")
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xticks([64, 128, 256])
        ax.set_xticklabels(["64", "128", "256"])
        ax.set_xlabel("resolution (px)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("ms (one core)")
    axes[1].legend(fontsize=7, loc="upper left")
    fig.suptitle("GEECO control step on one Xeon core: tract engines vs onnxruntime (same run)")
    fig.tight_layout()
    fig.savefig(png, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("jsonl", help="cargo bench --bench geeco_bench -- --json output ('-' for stdin)")
    ap.add_argument("--png", default="docs/img/bench_scaling.png")
    a = ap.parse_args(argv)
    rows = load(a.jsonl)
    if not rows:
        print("no benchmark rows found", file=sys.stderr)
        return 1
    print(table(rows))
    if a.png:
        plot(rows, a.png)
        print(f"\nwrote {a.png}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
