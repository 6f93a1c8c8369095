#!/usr/bin/env bash
# Realtime soak, not part of CI: the daemon at 25 Hz against the simulator for MINUTES, on a
# quiet machine and with stress-ng loading the other core and memory. Beside it, in the same
# run, cyclictest (Debian's rt-tests) on the daemon's core, for what the machine itself can do:
# one priority above the daemon and woken at the daemon's period, so it sees the core as the
# daemon would and takes a few microseconds of it 25 times a second. The simulator stands in
# for the robot's own computer: it runs SCHED_FIFO on the other core, so stress-ng loads that
# core without starving the camera clock. Writes OUT/soak.md (the table) and the raw reports.
#
#   bash scripts/soak.sh [MINUTES=60] [OUT=out/soak] [CONDITIONS="quiet loaded"]
#
# Needs root (SCHED_FIFO, mlockall) and the release build (scripts/demo.sh makes it).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
MINUTES="${1:-60}"
OUT="${2:-out/soak}"
CONDITIONS="${3:-quiet loaded}"
CPU=1                       # the daemon's core in rt_config/default.toml
SIM_CPU=0                   # the other core: simulator (and stress-ng when loaded)
SIM_PRIORITY=70             # below the daemon's 80
MODEL=models/geeco-f_goal2cube2-pick_64.onnx
mkdir -p "$OUT"

for tool in cyclictest stress-ng; do
    command -v "$tool" >/dev/null || { apt-get install -y -q rt-tests stress-ng >/dev/null; break; }
done
[ -x target/release/geeco ] && [ -x target/release/hil_sim ] || cargo build --release --locked -p geeco -p hil_sim

# One 200-step episode takes 8 s at 25 Hz.
EPISODES=$(( MINUTES * 60 / 8 ))
LOAD_PID=""
start_load() {
    # The other core busy, and memory traffic, as a loaded robot computer would have.
    stress-ng --cpu 1 --vm 1 --vm-bytes 2G --taskset "$SIM_CPU" --quiet &
    LOAD_PID=$!
}
stop_load() { [ -n "$LOAD_PID" ] && kill "$LOAD_PID" 2>/dev/null; wait "$LOAD_PID" 2>/dev/null || true; LOAD_PID=""; }
trap stop_load EXIT

for cond in $CONDITIONS; do
    echo "soak: $cond, daemon + simulator for $MINUTES min"
    [ "$cond" = loaded ] && start_load
    prefix="soak-$cond-$$"
    sed "s#^report = .*#report = \"$OUT/$cond.daemon.json\"#" rt_config/default.toml > "$OUT/$cond.toml"
    target/release/geeco run --config "$OUT/$cond.toml" --model "$MODEL" --prefix "$prefix" \
        2> "$OUT/$cond.daemon.log" &
    daemon=$!
    cyclictest -m -q -p 81 -a "$CPU" -t 1 -i 40000 -D "${MINUTES}m" -h 200000 \
        > "$OUT/$cond.cyclictest.txt" &
    cyclic=$!
    # The camera's core too: the frame's release carries its latency as well.
    cyclictest -m -q -p "$((SIM_PRIORITY + 1))" -a "$SIM_CPU" -t 1 -i 40000 -D "${MINUTES}m" \
        -h 200000 > "$OUT/$cond.cyclictest-sim.txt" &
    cyclic_sim=$!
    chrt -f "$SIM_PRIORITY" taskset -c "$SIM_CPU" target/release/hil_sim serve --scenario goal2cube2-pick --mode realtime --prefix "$prefix" \
        --episodes "$EPISODES" --steps 200 --seed 7 --report "$OUT/$cond.serve.json" \
        > "$OUT/$cond.serve.txt" 2> "$OUT/$cond.serve.log" || true
    kill -TERM "$daemon"; wait "$daemon" || true
    wait "$cyclic" "$cyclic_sim" || true
    stop_load
done

python3 - "$OUT" "$MINUTES" $CONDITIONS <<'EOF'
import json, sys
out, minutes, conditions = sys.argv[1], float(sys.argv[2]), sys.argv[3:]

def cyclic(path):
    """max and p99.9 (us) from cyclictest's histogram output (-h)."""
    counts, mx = [], None
    for line in open(path):
        if line.startswith("#"):
            if "Max Latencies" in line:
                mx = int(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            counts.append((int(parts[0]), int(parts[1])))
    total = sum(c for _, c in counts)
    acc, p999 = 0, None
    for us, c in counts:
        acc += c
        if p999 is None and acc >= 0.999 * total:
            p999 = us
    return mx, p999, total

rows = ["| condition | ticks | misses | misses / h | latency p50 / p99 / p99.9 / max (ms) "
        "| release jitter p99.9 / max (ms) | wake p99.9 / max (ms) | tick memory "
        "| cyclictest, daemon's core: p99.9 / max (ms) | cyclictest, camera's core: p99.9 / max (ms) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
for cond in conditions:
    d = json.load(open(f"{out}/{cond}.daemon.json"))
    lat, jit, wake, mem = d["latency_ms"], d["release_jitter_ms"], d["wake_ms"], d["tick_memory"]
    mx, p999, n = cyclic(f"{out}/{cond}.cyclictest.txt")
    smx, sp999, sn = cyclic(f"{out}/{cond}.cyclictest-sim.txt")
    rows.append(
        f"| {cond} | {d['ticks']} | {d['deadline_misses']} | {d['deadline_misses'] * 60 / minutes:.1f} "
        f"| {lat['p50']:.2f} / {lat['p99']:.2f} / {lat['p999']:.2f} / {lat['max']:.2f} "
        f"| {jit['p999']:.2f} / {jit['max']:.2f} | {wake['p999']:.2f} / {wake['max']:.2f} "
        f"| {mem['system_allocations']} alloc, {mem['page_faults_minor']} / {mem['page_faults_major']} faults "
        f"| {p999 / 1000:.2f} / {mx / 1000:.2f} ({n} samples) | {sp999 / 1000:.2f} / {smx / 1000:.2f} ({sn} samples) |")
open(f"{out}/soak.md", "w").write(f"{minutes:g} min per condition\n\n" + "\n".join(rows) + "\n")
print("\n".join(rows))
EOF
