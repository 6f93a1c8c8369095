#!/usr/bin/env bash
# Realtime soak, not part of CI: the daemon at 25 Hz against the simulator for MINUTES, on a
# quiet machine and with stress-ng loading the other core and memory. Beside it, in the same
# run, cyclictest (Debian's rt-tests) on the daemon's core, for what the machine itself can do:
# one priority above the daemon, twice: woken at the daemon's period (40 ms), whose percentiles
# compare with the daemon's, and every millisecond (cyclictest's usual interval), which sees
# every stall of the core longer than 1 ms. Each takes a few microseconds per wake-up. The daemon
# itemises each missed tick in its report (wall time against the thread's CPU time), which the
# table's notes list. The simulator stands in
# for the robot's own computer: it runs SCHED_FIFO on the other core, so stress-ng loads that
# core without starving the camera clock. Writes OUT/soak.md (the table), OUT/soak_latency.png
# (the histogram, scripts/soak_report.py) and the raw reports.
#
#   bash scripts/soak.sh [MINUTES=60] [OUT=out/soak] [CONDITIONS="quiet loaded"]
#
# Before the first condition, WARMUP_EPISODES (default 8, about a minute; 0 = none) run the
# same daemon and simulator unmeasured: in earlier hours the misses clustered in the first
# minute, while the processes started (docs/realtime.md). Its reports go to OUT/warmup.* and
# into no table.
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
# Memory compaction may move mlocked pages, and a tick that touches one while it moves takes a
# minor fault (seen once in a quiet hour; the daemon warns at setup). Off for the soak, as on
# PREEMPT_RT kernels; the machine's own setting comes back at exit.
COMPACT=/proc/sys/vm/compact_unevictable_allowed
OLD_COMPACT=$(cat "$COMPACT" 2>/dev/null || true)
[ -w "$COMPACT" ] && echo 0 > "$COMPACT"
restore() { stop_load; [ -n "$OLD_COMPACT" ] && echo "$OLD_COMPACT" > "$COMPACT" || true; }
trap restore EXIT

# run NAME EPISODES [cyclictest]: the daemon against the simulator for EPISODES episodes,
# writing OUT/NAME.*; with "cyclictest", beside it on both cores for the whole run.
run() {
    local name="$1" episodes="$2" with_cyclictest="${3:-}"
    local prefix="soak-$name-$$"
    sed "s#^report = .*#report = \"$OUT/$name.daemon.json\"#" rt_config/default.toml > "$OUT/$name.toml"
    target/release/geeco run --config "$OUT/$name.toml" --model "$MODEL" --prefix "$prefix" \
        2> "$OUT/$name.daemon.log" &
    local daemon=$!
    # Each core: one cyclictest at the loop's 40 ms (percentiles that compare with the daemon's)
    # and one every 1 ms (sees every stall over 1 ms). cyclictest -h runs all threads of one
    # process at one interval, hence two processes.
    local cyclic=()
    if [ -n "$with_cyclictest" ]; then
        for spec in "$CPU 81 cyclictest" "$SIM_CPU $((SIM_PRIORITY + 1)) cyclictest-sim"; do
            read -r cpu prio tool <<<"$spec"
            for interval in 40000 1000; do
                suffix=$([ "$interval" = 1000 ] && echo -1ms || true)
                cyclictest -m -q -p "$prio" -a "$cpu" -t 1 -i "$interval" -D "${MINUTES}m" \
                    -h 200000 > "$OUT/$name.$tool$suffix.txt" &
                cyclic+=($!)
            done
        done
    fi
    sleep 2  # the daemon's warm-up and cyclictest's set-up done before the first frame
    chrt -f "$SIM_PRIORITY" taskset -c "$SIM_CPU" target/release/hil_sim serve --scenario goal2cube2-pick --mode realtime --prefix "$prefix" \
        --episodes "$episodes" --steps 200 --seed 7 --report "$OUT/$name.serve.json" \
        > "$OUT/$name.serve.txt" 2> "$OUT/$name.serve.log" || true
    kill -TERM "$daemon"; wait "$daemon" || true
    [ ${#cyclic[@]} -eq 0 ] || wait "${cyclic[@]}" || true
}

WARMUP_EPISODES="${WARMUP_EPISODES:-8}"
if [ "$WARMUP_EPISODES" -gt 0 ]; then
    echo "soak: warm-up, $WARMUP_EPISODES episodes unmeasured"
    run warmup "$WARMUP_EPISODES"
fi
for cond in $CONDITIONS; do
    echo "soak: $cond, daemon + simulator for $MINUTES min"
    [ "$cond" = loaded ] && start_load
    run "$cond" "$EPISODES" cyclictest
    stop_load
done

# The table (OUT/soak.md) and the latency histogram (OUT/soak_latency.png).
[ -x .venv/bin/python ] || bash scripts/setup_python.sh
.venv/bin/python scripts/soak_report.py "$OUT" "$MINUTES" $CONDITIONS
