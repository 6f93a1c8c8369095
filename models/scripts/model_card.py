"""Writes a model card for a shipped ONNX policy from its training run and its evaluation report.

    .venv/bin/python models/scripts/model_card.py --onnx models/X.onnx --run runs/X \
        --eval out/eval_X.json --out models/X.md [--command "..."]...

Every figure in the card is read from those files (training config and summary, the
`hil_sim eval` report); nothing is typed in by hand.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re

import onnx

from geeco_models.train import lr_at


ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def _json(path: str) -> dict:
    return json.load(open(path)) if os.path.exists(path) else {}


def noise_text(cfg: dict) -> str:
    """How the run's dataset folders were recorded: execution noise, per folder when several."""
    data = cfg.get("data", "")
    parts = []
    for root in [data] if isinstance(data, str) else data:
        meta = _json(os.path.join(root, "meta.json"))
        noise = meta.get("noise") or {}
        policy = meta.get("on_policy")
        if policy:
            text = (f"collected on-policy (DAgger: `{policy['model']}` driving, expert command "
                    f"executed with probability {policy['beta']}, every state labelled by the "
                    "relabelling expert)")
        elif not noise.get("rate") or not (noise.get("sigma") or noise.get("contact_sigma")):
            text = "without execution noise"
        else:
            text = f"with execution noise sigma {noise.get('sigma', 0)} in free space"
            if noise.get("contact_sigma"):
                text += f" and {noise['contact_sigma']} in the contact phases"
            text += f" at rate {noise['rate']}"
        parts.append(text if isinstance(data, str) else f"`{os.path.basename(root)}` {text}")
    if parts == ["without execution noise"]:
        return ""
    return f" recorded {', '.join(parts)} (labels clean)"


def schedule_text(s: dict, lr: float) -> str:
    if s.get("lr_decay_from") is None:
        return f"{lr}"
    return f"{lr} to step {s['lr_decay_from']}, then linear to {s.get('lr_final')} at step {s.get('steps')}"


def lr_text(cfg: dict) -> str:
    """The run's schedule, with the earlier ones it was resumed from (train.py keeps them)."""
    parts, start = [], 0
    for s in cfg.get("earlier_schedules", []) + [cfg]:
        if start and s.get("lr_decay_from") is not None and start >= s["lr_decay_from"]:
            at = lr_at(start, cfg["lr"], s["steps"], s["lr_decay_from"], s["lr_final"])
            parts.append(f"from step {start} (resumed): linear from {at:.2g} to {s['lr_final']} "
                         f"at step {s['steps']}")
        else:
            text = schedule_text(s, cfg.get("lr"))
            parts.append(text if start == 0 else f"from step {start} (resumed): {text}")
        start = s.get("until_step")
    return "; ".join(parts)


def card_wall_s(card: str) -> float:
    """The total training wall time an earlier card states (its "in all" line, else its run's)."""
    text = open(card).read() if os.path.exists(card) else ""
    found = re.search(r"Training wall time in all: (\d+) s", text) or re.search(
        r"Wall time, s: (\d+)", text)
    if not found:
        raise SystemExit(f"{card}: no training wall time found; the card of a warm-start model "
                         "must lie beside its .onnx")
    return float(found.group(1))


def pct(m: dict) -> str:
    return f"{100 * m['rate']:.1f} ± {100 * m['half_width']:.1f}"


def candidate_name(path: str, run: str) -> str:
    """A checkpoint of the run by its file name; one from elsewhere (a sibling run, the base
    .onnx) by its path from the repository root."""
    if os.path.dirname(os.path.abspath(path)) == os.path.abspath(run):
        return os.path.basename(path)
    return os.path.relpath(path, ROOT)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--onnx", required=True)
    p.add_argument("--run", required=True, help="training run folder (config.json, summary.json)")
    p.add_argument("--eval", required=True, action="append", help="hil_sim eval report(s)")
    p.add_argument("--out", required=True)
    p.add_argument("--command", action="append", default=[], help="reproduction commands, in order")
    a = p.parse_args()

    meta = {e.key: e.value for e in onnx.load(a.onnx, load_external_data=False).metadata_props}
    cfg = json.load(open(os.path.join(a.run, "config.json")))
    summary_path = os.path.join(a.run, "summary.json")
    summary = json.load(open(summary_path)) if os.path.exists(summary_path) else {}
    size_mb = os.path.getsize(a.onnx) / 1e6

    lines = [
        f"# {os.path.basename(a.onnx)}",
        "",
        f"GEECO variant `{meta.get('geeco.variant')}` at {meta.get('geeco.res')} px, K = {meta.get('geeco.k')}, "
        f"lambda = {meta.get('geeco.lambda')}, trained on `{meta.get('geeco.dataset')}` "
        f"for {meta.get('geeco.train_steps')} steps (code commit {meta.get('geeco.commit')}). "
        f"{size_mb:.1f} MB, float32.",
        "",
        "## Training",
        "",
        f"- Data: {cfg.get('train_episodes')} training episodes ({cfg.get('train_windows')} windows) of "
        f"`{cfg.get('scenario')}` expert-labelled episodes{noise_text(cfg)}, "
        f"{cfg.get('val_episodes')} validation episodes for the validation loss.",
        f"- Optimiser: Adam, lr {lr_text(cfg)}, batch {cfg.get('batch')}, truncated-BPTT length {cfg.get('seq_len')}, "
        f"seed {cfg.get('seed')}, forward pass {'bf16 autocast' if cfg.get('amp') == 'bf16' else 'float32'}.",
        f"- Machine: {platform.processor() or platform.machine()}, device {cfg.get('device')}, "
        f"{cfg.get('threads')} thread(s), torch {cfg.get('torch')}.",
    ]
    for key, label in [("step", "Steps done"), ("wall_s_total", "Wall time, s"),
                       ("best_val_action", "Best validation action loss"),
                       ("s_per_step_median", "Median s per step"),
                       ("windows_per_s", "Throughput, windows/s")]:
        if key in summary:
            v = summary[key]
            lines.append(f"- {label}: {v:.4g}" if isinstance(v, float) else f"- {label}: {v}")
    wall = summary.get("wall_s_total", 0.0)
    link = cfg
    while link.get("init_from"):  # the warm-start chain, newest first
        if link["init_from"].endswith(".onnx"):  # an exported model: its card lies beside it
            base_wall = card_wall_s(link["init_from"][:-len(".onnx")] + ".md")
            wall += base_wall
            lines.append(
                f"- Warm start: the exported model `{os.path.relpath(link['init_from'], ROOT)}` "
                f"(step {link.get('init_from_step')}, trained on `{link.get('init_from_dataset')}`; "
                f"its own card beside it gives {base_wall:.0f} s of training in all).")
            break
        base_dir = os.path.dirname(link["init_from"])
        base = _json(os.path.join(base_dir, "summary.json"))
        base_cfg = _json(os.path.join(base_dir, "config.json"))
        wall += base.get("wall_s_total", 0.0)
        lines.append(
            f"- Warm start: the weights of `{os.path.relpath(link['init_from'], ROOT)}` (step "
            f"{link.get('init_from_step')}, trained on `{link.get('init_from_dataset')}` with lr "
            f"{lr_text(base_cfg)}, {base_cfg.get('threads')} thread(s), "
            f"{'bf16' if base_cfg.get('amp') == 'bf16' else 'float32'}, "
            f"{base.get('wall_s_total', float('nan')):.0f} s in that run).")
        link = base_cfg
    if cfg.get("init_from"):
        lines.append(f"- Training wall time in all: {wall:.0f} s ({wall / 60:.0f} min).")
    sel = _json(os.path.join(a.run, "selection.json"))
    lines += ["", "## Selection", ""]
    if sel:
        order = sel["order"]
        lines += [
            f"Closed loop on the validation split (`hil_sim eval --split val`, {sel['trials']} trials "
            f"each, lockstep), ranked by {', then '.join(order)} (`models/scripts/select_checkpoint.py`):",
            "",
            "| checkpoint | step | " + " | ".join(order) + " |",
            "| --- | --- | " + " | ".join("---" for _ in order) + " |",
        ]
        for c in sel["candidates"]:
            mark = " (selected)" if c["checkpoint"] == sel["selected"]["checkpoint"] else ""
            lines.append(f"| {candidate_name(c['checkpoint'], a.run)}{mark} | {c['step']} | "
                         + " | ".join(f"{100 * c[m]:.0f} %" for m in order) + " |")
    else:
        lines.append(f"{cfg.get('selection')}.")
    lines += ["", "## Closed-loop success (hil_sim eval, held-out test split)", ""]
    for path in a.eval:
        r = json.load(open(path))
        m = r["metrics"]
        names = [n for n in ("reach", "pick", "place", "push") if n in m]
        lat = r.get("latency_ms", {})
        lines += [
            f"`{r['scenario']}`, {r['trials']} trials, {r['mode']}, complete: {r.get('complete')}",
            "",
            "| " + " | ".join(names) + " |",
            "| " + " | ".join("---" for _ in names) + " |",
            "| " + " | ".join(pct(m[n]) for n in names) + " |",
            "",
            f"Controller latency (capture to command): p50 {lat.get('p50', float('nan')):.2f} ms, "
            f"p99 {lat.get('p99', float('nan')):.2f} ms, max {lat.get('max', float('nan')):.2f} ms; "
            f"deadline misses {r.get('deadline_misses')}, late commands {r.get('late_commands')}, ticks {r.get('ticks')}.",
            "",
        ]
    if a.command:
        lines += ["## Reproduce", "", "```sh", *a.command, "```", ""]
    with open(a.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
