"""How much the machine itself stretches a fixed computation at the control rate.

    python3 scripts/vm_stall_probe.py [--cpu 1] [--periods 500] [--busy]

Runs a fixed ~10 ms numpy computation (40 256x256 float32 matmuls, one thread) every 40 ms,
pinned to one CPU, with nothing of geeco running, and prints median / p99 / max of its duration
and how many periods took over 3x the median. On a dedicated core these stay near the median;
on a VM whose vCPUs the host deschedules they do not, and no controller can beat that floor.
--busy spins between periods instead of sleeping.
"""

import argparse
import os
import time

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cpu", type=int, default=1)
    p.add_argument("--periods", type=int, default=500)
    p.add_argument("--busy", action="store_true")
    a = p.parse_args()
    os.sched_setaffinity(0, {a.cpu})
    m = np.random.default_rng(0).random((256, 256), dtype=np.float32)
    times = []
    deadline = time.perf_counter()
    for _ in range(a.periods):
        deadline += 0.040
        t0 = time.perf_counter()
        for _ in range(40):
            m @ m
        times.append((time.perf_counter() - t0) * 1e3)
        if a.busy:
            while time.perf_counter() < deadline:
                pass
        elif (left := deadline - time.perf_counter()) > 0:
            time.sleep(left)
    t = np.array(times)
    med = np.median(t)
    print(f"CPU {a.cpu}, {a.periods} periods of 40 ms{' (busy wait)' if a.busy else ''}: "
          f"p50 {med:.2f} ms, p99 {np.percentile(t, 99):.2f} ms, max {t.max():.2f} ms, "
          f"{int((t > 3 * med).sum())} periods over 3x the median")


if __name__ == "__main__":
    main()
