"""The soak's table and latency histogram, from the files scripts/soak.sh leaves in OUT.

    .venv/bin/python scripts/soak_report.py OUT MINUTES CONDITION...

For each condition: the daemon's JSON report (OUT/COND.daemon.json), the simulator's
(OUT/COND.serve.json), and cyclictest's histogram output on the daemon's core and on the
camera's, woken every 40 ms (OUT/COND.cyclictest.txt, OUT/COND.cyclictest-sim.txt) and every
1 ms (the same with -1ms before .txt; only their max is shown, as the 40 ms percentiles are the
ones that compare with the loop's). Needs the reports of this version of the daemon (with
`misses`, `faulting_ticks` and `connect_page_faults`). Writes OUT/soak.md (a Markdown table)
and OUT/soak_latency.png (capture-to-command latency per condition, with cyclictest's wake-up
latency on the daemon's core beside it, both on a log count axis). Below the table, each missed
tick as the daemon itemised it: its wall time against the CPU time the control thread got, so a
miss from a stalled or preempted thread is told apart from one whose own work ran late.
"""

from __future__ import annotations

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def cyclictest(path: str) -> dict:
    """cyclictest -h output: the histogram (us -> count), its max, p99.9 and sample count."""
    hist, mx = {}, None
    with open(path) as f:
        for line in f:
            if line.startswith("#"):
                if "Max Latencies" in line:
                    mx = int(line.split(":")[1].split()[0])
                continue
            parts = line.split()
            if len(parts) >= 2 and parts[0].isdigit() and int(parts[1]):
                hist[int(parts[0])] = int(parts[1])
    total = sum(hist.values())
    if not total:
        raise ValueError(f"{path}: no cyclictest samples")
    acc, p999 = 0, None
    for us in sorted(hist):
        acc += hist[us]
        if acc >= 0.999 * total:
            p999 = us
            break
    return {"hist": hist, "max_ms": mx / 1000, "p999_ms": p999 / 1000, "n": total}


def robot_side(d: dict, serve: dict) -> str:
    """Frames the daemon rejected, and steps at which the robot had no command answering the
    current frame by its own deadline (`missing`: it held the last one) or got one late: what a
    stall of either process costs the robot, which the daemon's deadline misses alone do not
    show (a robot whose own core stalls past its step deadline counts a step as missing while
    the daemon missed nothing)."""
    rejected = sum(d["counters"]["rejected_frames"].values())
    missing = sum(e["missing"] for e in serve["episodes"])
    late = sum(e["late"] for e in serve["episodes"])
    return f"{rejected} / {missing} / {late}"


def row(cond: str, d: dict, serve: dict, c: dict, cs: dict, c1: dict, cs1: dict,
        minutes: float) -> str:
    lat, jit, wake, mem = d["latency_ms"], d["release_jitter_ms"], d["wake_ms"], d["tick_memory"]
    return (f"| {cond} | {d['ticks']} | {d['deadline_misses']} "
            f"| {d['deadline_misses'] * 60 / minutes:.1f} "
            f"| {lat['p50']:.2f} / {lat['p99']:.2f} / {lat['p999']:.2f} / {lat['max']:.2f} "
            f"| {jit['p999']:.2f} / {jit['max']:.2f} | {wake['p999']:.2f} / {wake['max']:.2f} "
            f"| {mem['system_allocations']} alloc, {mem['page_faults_minor']} / "
            f"{mem['page_faults_major']} faults | {robot_side(d, serve)} "
            f"| {c['p999_ms']:.2f} / {c['max_ms']:.2f} / {c1['max_ms']:.2f} "
            f"| {cs['p999_ms']:.2f} / {cs['max_ms']:.2f} / {cs1['max_ms']:.2f} |")


def opt_ms(v: float | None) -> str:
    return "unknown" if v is None else f"{v:.0f} ms"


def misses(cond: str, d: dict) -> list[str]:
    """One line per itemised miss of the daemon's report (its `misses` block)."""
    m = d["misses"]
    lines = []
    for r in m["recorded"]:
        lines.append(f"- {cond}, frame {r['seq']}: {r['latency_ms']:.2f} ms after capture; wake "
                     f"{r['wake_ms']:.2f} ms, tick {r['tick_ms']:.2f} ms of which "
                     f"{r['tick_cpu_ms']:.2f} ms on the "
                     f"CPU and {r['off_cpu_ms']:.2f} ms off it ({r['voluntary_switches']} "
                     f"voluntary / {r['involuntary_switches']} involuntary switches); CPU stolen "
                     f"since the previous tick {opt_ms(r['steal_ms'])}")
    if m["unrecorded"]:
        lines.append(f"- {cond}: {m['unrecorded']} more misses, counted but not itemised")
    f = d["faulting_ticks"]
    lines += [f"- {cond}, page faults on tick {r['tick']} (frame {r['seq']}): {r['minor']} minor, "
              f"{r['major']} major" for r in f["recorded"]]
    if f["unrecorded"]:
        lines.append(f"- {cond}: {f['unrecorded']} more faulting ticks, not itemised")
    if d["connect_page_faults"]:
        lines.append(f"- {cond}: {d['connect_page_faults']} page faults connecting to the robot "
                     "at a task start (outside ticks)")
    return lines


def host() -> str:
    """The CPU the soak ran on (this script runs at the soak's end, on its machine): figures of
    one host do not carry over to another. A VM's model name can be as short as "AMD EPYC", so
    the family and model numbers go with it."""
    info = {}
    n = 0
    for ln in open("/proc/cpuinfo"):
        k, _, v = ln.partition(":")
        k = k.strip()
        n += k == "processor"
        info.setdefault(k, v.strip())
    return (f"{n} x {info.get('model name', 'unknown CPU')} "
            f"(family {info.get('cpu family', '?')}, model {info.get('model', '?')})")


def main(out: str, minutes: float, conditions: list[str]) -> None:
    rows = ["| condition | ticks | misses | misses / h | latency p50 / p99 / p99.9 / max (ms) "
            "| release jitter p99.9 / max (ms) | wake p99.9 / max (ms) | tick memory "
            "| frames rejected / robot steps without a current command / late commands "
            "| cyclictest, daemon's core: p99.9 / max every 40 ms, max every 1 ms (ms) "
            "| cyclictest, camera's core: the same (ms) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    missed: list[str] = []
    # At least 8 in wide: one condition's panel is too narrow for the title.
    fig, axes = plt.subplots(1, len(conditions), figsize=(max(8, 6 * len(conditions)), 4.2),
                             dpi=100, sharey=True, layout="constrained", squeeze=False)
    for ax, cond in zip(axes[0], conditions):
        d = json.load(open(f"{out}/{cond}.daemon.json"))
        c = cyclictest(f"{out}/{cond}.cyclictest.txt")
        cs = cyclictest(f"{out}/{cond}.cyclictest-sim.txt")
        c1 = cyclictest(f"{out}/{cond}.cyclictest-1ms.txt")
        cs1 = cyclictest(f"{out}/{cond}.cyclictest-sim-1ms.txt")
        serve = json.load(open(f"{out}/{cond}.serve.json"))
        rows.append(row(cond, d, serve, c, cs, c1, cs1, minutes))
        missed.extend(misses(cond, d))
        xs, ns = zip(*d["latency_histogram"])
        # One line per non-empty bucket: the tails are single samples far apart.
        ax.vlines(xs, 0.8, ns, color="#08519c", lw=1,
                  label="daemon: capture to command (10 us buckets)")
        cx = sorted(c["hist"])
        ax.vlines([x / 1000 for x in cx], 0.8, [c["hist"][x] for x in cx],
                  color="#d94801", lw=1,
                  label="cyclictest every 40 ms: wake-up latency on the daemon's core (1 us buckets)")
        deadline = d["config"]["loop"]["deadline_ms"]
        ax.axvline(deadline, color="black", ls="--", lw=1, label=f"deadline {deadline:g} ms")
        ax.set_yscale("log")
        ax.set_xscale("log")  # cyclictest's microseconds and the daemon's milliseconds on one axis
        ax.set_xlabel("ms (log scale)")
        n = d["deadline_misses"]
        ax.set_title(f"{cond}: {d['ticks']} ticks, {n} miss{'' if n == 1 else 'es'}, "
                     f"p99.9 {d['latency_ms']['p999']:.2f} ms")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("count (log scale)")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(2, len(conditions)), frameon=False)
    fig.suptitle(f"Soak, {minutes:g} min per condition, 25 Hz, {host()}")
    fig.savefig(f"{out}/soak_latency.png")
    text = f"{minutes:g} min per condition on {host()}\n\n" + "\n".join(rows) + "\n"
    text += ("\nMissed and faulting ticks:\n\n" + ("\n".join(missed) if missed else "none")
             + "\n")
    open(f"{out}/soak.md", "w").write(text)
    print(text, end="")


if __name__ == "__main__":
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3:])
