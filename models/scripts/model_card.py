"""Writes a model card for a shipped ONNX policy from its training run and its evaluation report.

    .venv/bin/python models/scripts/model_card.py --onnx models/X.onnx --run runs/X \
        --eval out/eval_X.json --out models/X.md [--reproduce models/reproduce/X.sh]

    # only the Hugging Face metadata (YAML front matter) of an existing card, from its reports
    .venv/bin/python models/scripts/model_card.py --onnx models/X.onnx \
        --eval models/reports/eval_X.json --metadata-only models/X.md

Every figure in the card is read from those files (training config, summary and metrics.jsonl,
the `hil_sim eval` report); nothing is typed in by hand. The card carries Hugging Face model-card
metadata (license, tags, datasets, `model-index` with the closed-loop success rates), written
through `huggingface_hub`'s `ModelCard`, and the run's training curve (models/img/). Where the
model is the end of a warm-start chain whose stages are listed in `reports/stages_<model>.json`
beside the card, the card also draws success against stage from it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re

import onnx
from huggingface_hub import EvalResult, ModelCard, ModelCardData

from geeco_models.plots import cumulative_wall_s, read_metrics, stage_curve, training_curve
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
        if meta.get("push_finish") == "redo-legs":
            text += ", the expert pushing a leg again that ended over 2.5 cm off (`--push-finish redo-legs`)"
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


def card_wall_s(card: str) -> float | None:
    """The total training wall time an earlier card states (its "in all" line, else its run's);
    None where no card with one lies beside the warm-start model."""
    text = open(card).read() if os.path.exists(card) else ""
    found = re.search(r"Training wall time in all: (\d+) s", text) or re.search(
        r"Wall time, s: (\d+)", text)
    return float(found.group(1)) if found else None


def shipped_checkpoint_text(run: str, sel: dict, summary: dict, averaged: bool) -> str | None:
    """The line naming the shipped checkpoint where the selection took one of this run's
    earlier steps, not its last (the run's own figures above are of its whole length), or a
    moving average of the weights (``averaged``: the ONNX carries ``geeco.ema``) rather than
    the raw weights."""
    chosen = sel.get("selected", {})
    step = chosen.get("step")
    ours = os.path.dirname(os.path.abspath(chosen.get("checkpoint", ""))) == os.path.abspath(run)
    if not ours or step is None or (step == summary.get("step") and not averaged):
        return None
    rows = read_metrics(run)[0] if os.path.exists(os.path.join(run, "metrics.jsonl")) else []
    walls = cumulative_wall_s(rows) if rows and all("wall_s" in r for r in rows) else []
    at = next((w for r, w in zip(rows, walls) if r.get("step") == step), None)
    what = f"the moving average of the weights at step {step}" if averaged else f"step {step}"
    return (f"- Shipped checkpoint: {what} of this run (the selection below)"
            + (f", reached after {at:.0f} s of it." if at is not None else "."))


def pct(m: dict) -> str:
    return f"{100 * m['rate']:.1f} ± {100 * m['half_width']:.1f}"


def candidate_name(path: str, run: str) -> str:
    """A checkpoint of the run by its file name; one from elsewhere (a sibling run, the base
    .onnx) by its path from the repository root."""
    if os.path.dirname(os.path.abspath(path)) == os.path.abspath(run):
        return os.path.basename(path)
    return os.path.relpath(path, ROOT)


def card_data(onnx_path: str, meta: dict, evals: list[dict]) -> ModelCardData:
    """The Hugging Face metadata: what the model is, what it was trained on, and its measured
    closed-loop success (one `model-index` entry per metric of each eval report)."""
    results = []
    for r in evals:
        for name, m in r["metrics"].items():
            if name not in ("reach", "pick", "place", "push"):
                continue
            results.append(EvalResult(
                task_type="robotics", task_name=f"goal-conditioned {r['scenario']}",
                dataset_type="hil_sim", dataset_name=f"hil_sim {r['scenario']} held-out tasks",
                dataset_config=r["scenario"], dataset_split=r.get("split", "test"),
                dataset_args={"dataset_seed": r.get("seed"), "trials": r["trials"],
                              "mode": r["mode"], "steps": r.get("steps")},
                metric_type="success_rate", metric_name=f"{name} success (%)",
                metric_value=round(100 * m["rate"], 1)))
    variant = meta.get("geeco.variant", "geeco")
    return ModelCardData(
        model_name=os.path.basename(onnx_path)[:-len(".onnx")],
        license="other", license_name="mit-or-apache-2.0", license_link="../LICENSE",
        library_name="onnx", pipeline_tag="robotics",
        tags=["robotics", "imitation-learning", "visuomotor-control", "goal-conditioned",
              "mujoco", "onnx", "tract", variant, "dynamic-images"],
        datasets=hub_datasets(meta.get("geeco.dataset", "")) or None,
        metrics=["success_rate"], eval_results=results or None)


def hub_datasets(dataset_id: str) -> list[str]:
    """Hub-style ids (``geeco/<folder>``, as ``to_lerobot --repo-id`` would name an export) of
    the data folders in a model's dataset id: ``folder:scenario:r64:n3000:hash``, several joined
    by ``+``."""
    return [f"geeco/{part.split(':')[0]}" for part in dataset_id.split("+") if part]


def write_card(path: str, data: ModelCardData, body: str) -> None:
    card = ModelCard(f"---\n{data.to_yaml()}\n---\n\n{body.lstrip()}")
    ModelCard(str(card))  # parses the front matter back: a malformed one raises here
    card.save(path)


def stage_lines(card: str, name: str) -> list[str]:
    """The chain's success-per-stage chart and its note, where `reports/stages_<name>.json`
    lies beside the card; nothing otherwise."""
    folder = os.path.dirname(os.path.abspath(card))
    chain_path = os.path.join(folder, "reports", f"stages_{name}.json")
    if not os.path.exists(chain_path):
        return []
    chain = _json(chain_path)
    stage_curve(chain, os.path.join(folder, "img", f"{name}_stages.png"))
    return ["", f"Across the warm-start chain (`reports/stages_{name}.json`): {chain['note']}",
            "", f"![success per stage](img/{name}_stages.png)"]


def onnx_meta(path: str) -> dict:
    return {e.key: e.value for e in onnx.load(path, load_external_data=False).metadata_props}


def deadband_text(units: str, sel: dict | None) -> str:
    """What the card says about the model's own deadband (``geeco.deadband``)."""
    scored = (sel or {}).get("deadband", 0.0)
    if not scored:
        how = "the selection above was scored without it"
    elif f"{scored:g}" == units:
        how = f"every candidate above was scored with it (`select_checkpoint.py --deadband {scored:g}`)"
    else:
        how = f"the selection above was scored with the deadband {scored:g}"
    return (f"The file carries the daemon's deadband `geeco.deadband = {units}`: a move below "
            f"{units} units on every axis is sent as no move, unless the daemon's config or "
            f"`--deadband` says otherwise (docs/contracts.md §2); {how}.")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--onnx", required=True)
    p.add_argument("--run", help="training run folder (config.json, summary.json, metrics.jsonl)")
    p.add_argument("--eval", required=True, action="append", help="hil_sim eval report(s)")
    p.add_argument("--out", help="the card to write")
    p.add_argument("--reproduce", help="the script that reproduces this model from nothing")
    p.add_argument("--metadata-only", metavar="CARD",
                   help="rewrite only the front matter of this existing card, keeping its text")
    a = p.parse_args()
    meta = onnx_meta(a.onnx)
    evals = [json.load(open(e)) for e in a.eval]
    if a.metadata_only:
        text = open(a.metadata_only).read()
        body = ModelCard(text).text if text.startswith("---\n") else text
        write_card(a.metadata_only, card_data(a.onnx, meta, evals), body)
        print(f"wrote the metadata of {a.metadata_only}")
        return
    if not (a.run and a.out):
        p.error("--run and --out are required (or --metadata-only CARD)")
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
    if cfg.get("ema"):
        lines.append(f"- Moving average of the weights (`train --ema`): decay {cfg['ema']}, kept "
                     "beside the raw weights (`ema_last.pt`, and `ema_step_N.pt` with "
                     "`--keep-every`).")
    for key, label in [("step", "Steps done"), ("wall_s_total", "Wall time, s"),
                       ("best_val_action", "Best validation action loss"),
                       ("s_per_step_median", "Median s per step"),
                       ("windows_per_s", "Throughput, windows/s")]:
        if key in summary:
            v = summary[key]
            lines.append(f"- {label}: {v:.4g}" if isinstance(v, float) else f"- {label}: {v}")
    sel = _json(os.path.join(a.run, "selection.json"))
    shipped = shipped_checkpoint_text(a.run, sel, summary, "geeco.ema" in meta)
    if shipped:
        lines.append(shipped)
    wall = summary.get("wall_s_total", 0.0)
    link = cfg
    while link.get("init_from"):  # the warm-start chain, newest first
        if link["init_from"].endswith(".onnx"):  # an exported model: its card lies beside it
            base_wall = card_wall_s(link["init_from"][:-len(".onnx")] + ".md")
            wall += base_wall or 0.0
            told = (f"its own card beside it gives {base_wall:.0f} s of training in all"
                    if base_wall is not None else
                    "no card beside it, so its training time is not counted below")
            lines.append(
                f"- Warm start: the exported model `{os.path.relpath(link['init_from'], ROOT)}` "
                f"(step {link.get('init_from_step')}, trained on `{link.get('init_from_dataset')}`; "
                f"{told}).")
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
    curve = os.path.join(os.path.dirname(os.path.abspath(a.out)), "img",
                         os.path.basename(a.onnx)[:-len(".onnx")] + "_training.png")
    training_curve(a.run, curve, f"{os.path.basename(a.onnx)}: training run {os.path.basename(a.run)}")
    lines += ["", f"![training curve](img/{os.path.basename(curve)})"]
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
                         # one decimal: 200 trials resolve half a percent, and ties matter
                         + " | ".join(f"{100 * c[m]:.1f} %" for m in order) + " |")
    else:
        lines.append(f"{cfg.get('selection')}.")
    if meta.get("geeco.deadband"):
        lines += ["", deadband_text(meta["geeco.deadband"], sel)]
    lines += stage_lines(a.out, os.path.basename(a.onnx)[:-len(".onnx")])
    lines += ["", "## Closed-loop success (hil_sim eval)", ""]
    for r in evals:
        m = r["metrics"]
        names = [n for n in ("reach", "pick", "place", "push") if n in m]
        lat = r.get("latency_ms", {})
        lines += [
            f"`{r['scenario']}`, {r.get('split', 'test')} split of seed {r.get('seed')}, "
            f"{r['trials']} trials, {r['mode']}"
            + (f", the daemon's deadband {r['deadband']:g}" if r.get("deadband") else "")
            + f", complete: {r.get('complete')}",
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
    if a.reproduce:
        lines += ["## Reproduce", "", "From nothing (recording, training chain, selection, evaluation):",
                  "", "```sh", f"bash {os.path.relpath(a.reproduce, ROOT)}", "```", ""]
    write_card(a.out, card_data(a.onnx, meta, evals), "\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
