#!/usr/bin/env python3
"""Time one ONNX policy in onnxruntime on one CPU core, the reference `geeco_bench` (cargo bench) compares to.

    .venv/bin/python models/scripts/ort_bench.py MODEL.onnx [--iters 200] [--warmup 20] [--cpu N]
        [--period-ms 40] [--priority 0] [--opt all|extended|basic|disable]

The session is single-threaded and sequential (intra_op_num_threads = 1, inter_op_num_threads
= 1, ORT_SEQUENTIAL, no spinning), and the process pins itself to one CPU with
os.sched_setaffinity before the session is created (default: the first CPU of the current
affinity mask; `geeco_bench` (cargo bench) passes the core it pinned itself to). With --priority > 0 it also
takes SCHED_FIFO at that priority, and with --period-ms > 0 it starts one call every period
(like the 25 Hz control loop); it locks its memory (mlockall) once the session is built: all
exactly as `geeco_bench` (cargo bench) times tract. Inputs follow the contract
(docs/contracts.md §2): images uniform in [0, 1], joints in [-2, 2] rad, zero h and c; the state
outputs are fed back into the next call like the controller does. Each timed call is
`session.run` on preallocated numpy inputs (binding overhead included, as in a real caller).

Prints one JSON object on stdout:

    {"model", "cpu", "iters", "warmup", "p50_ms", "p99_ms", "max_ms", "mean_ms", "min_ms",
     "ort_version", "graph_optimization", "sched_fifo", "mlockall", "period_ms"}
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def lock_memory() -> bool:
    """mlockall(MCL_CURRENT | MCL_FUTURE), as `geeco_bench` (cargo bench) and the daemon do."""
    import ctypes

    try:
        return ctypes.CDLL(None, use_errno=True).mlockall(1 | 2) == 0
    except OSError:
        return False


def set_fifo(priority: int) -> bool:
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except OSError as e:
        print(f"ort_bench: SCHED_FIFO {priority} refused ({e}); default scheduler", file=sys.stderr)
        return False


def pin(cpu: int | None) -> int:
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if cpu is None else cpu
    os.sched_setaffinity(0, {cpu})
    return cpu


def inputs_for(sess, rng):
    feeds = {}
    for i in sess.get_inputs():
        shape = [d if isinstance(d, int) else 1 for d in i.shape]
        if i.name in ("h", "c"):
            x = np.zeros(shape, np.float32)
        elif i.name.startswith("joints"):
            x = rng.uniform(-2.0, 2.0, shape).astype(np.float32)
        else:
            x = rng.uniform(0.0, 1.0, shape).astype(np.float32)
        feeds[i.name] = x
    return feeds


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--iters", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: first allowed)")
    ap.add_argument("--period-ms", type=float, default=0.0,
                    help="start one call every this many ms (0: back to back)")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: default scheduler)")
    ap.add_argument("--opt", default="all", choices=("all", "extended", "basic", "disable"))
    a = ap.parse_args(argv)
    # Pin before onnxruntime creates any thread, and keep every thread pool at one thread.
    cpu = pin(a.cpu)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.graph_optimization_level = {
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    }[a.opt]
    sess = ort.InferenceSession(a.model, so, providers=["CPUExecutionProvider"])
    feeds = inputs_for(sess, np.random.default_rng(0))
    names = [o.name for o in sess.get_outputs()]
    ih, ic = names.index("h_out"), names.index("c_out")
    fifo = set_fifo(a.priority)
    locked = lock_memory()
    period_ns = int(a.period_ms * 1e6)
    times = []
    nxt = time.monotonic_ns()
    for it in range(a.warmup + a.iters):
        if period_ns > 0:
            nxt += period_ns
            delay = nxt - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
        t0 = time.perf_counter_ns()
        out = sess.run(names, feeds)
        dt = time.perf_counter_ns() - t0
        feeds["h"], feeds["c"] = out[ih], out[ic]
        if it >= a.warmup:
            times.append(dt / 1e6)
    t = np.sort(np.asarray(times))
    q = lambda p: float(np.quantile(t, p, method="higher"))  # noqa: E731
    print(json.dumps({
        "model": a.model, "cpu": cpu, "iters": a.iters, "warmup": a.warmup,
        "p50_ms": q(0.5), "p99_ms": q(0.99), "max_ms": float(t[-1]), "mean_ms": float(t.mean()),
        "min_ms": float(t[0]), "ort_version": ort.__version__, "graph_optimization": a.opt,
        "sched_fifo": fifo, "mlockall": locked, "period_ms": a.period_ms,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
