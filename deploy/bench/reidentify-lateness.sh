#!/usr/bin/env bash
# The robot loop's lateness and overruns with and without online re-identification: pairs of
# loopback runs (warm-oil rig, tuner on, the operator's sine), alternating off/on, each pair's
# figures from the robot's summary line. Usage: deploy/bench/reidentify-lateness.sh [PAIRS] [SECONDS]
# (defaults 3 and 40). Needs the release binaries (cargo build --release -p teleop-robot
# -p teleop-operator); writes its logs to ${OUT:-/tmp/reidentify-lateness}.
set -euo pipefail
cd "$(dirname "$0")/../.."
pairs=${1:-3}
secs=${2:-40}
bin=${CARGO_TARGET_DIR:-target}/release
out=${OUT:-/tmp/reidentify-lateness}
mkdir -p "$out"
port=$((17500 + RANDOM % 1000))
for i in $(seq 1 "$pairs"); do
  for mode in off on; do
    port=$((port + 1))
    extra=()
    [ "$mode" = on ] && extra=(--reidentify)
    timeout $((secs + 50)) "$bin/teleop-robot" run --zenoh deploy/zenoh/loopback-robot.json5 \
      --listen "tcp/127.0.0.1:$port" --rig deploy/rigs/warm-oil.toml "${extra[@]}" \
      --duration-s $((secs + 5)) >"$out/robot-$mode-$i.jsonl" 2>"$out/robot-$mode-$i.log" &
    robot=$!
    sleep 1
    timeout $((secs + 30)) "$bin/teleop-operator" run --zenoh deploy/zenoh/loopback-operator.json5 \
      --connect "tcp/127.0.0.1:$port" --intent sine --duration-s "$secs" --headless \
      >"$out/op-$mode-$i.jsonl" 2>"$out/op-$mode-$i.log" || true
    wait "$robot" || true
    tail -n 1 "$out/robot-$mode-$i.jsonl" | python3 -c "
import json, sys
d = json.loads(sys.stdin.read()); l = d['loop']; r = d.get('reidentification')
line = f\"$mode $i: lateness p50 {l['late_p50_us']} p99 {l['late_p99_us']} max {l['late_max_us']} us, overruns {l['overruns']} of {l['ticks']} ticks, searches {d.get('searches')}\"
if r:
    line += f\"; updates {r['updates']} (swaps {r['swaps']}), dropped {r['dropped']}, queue drops {r['queue_drops']}, busy {r['busy_ms']:.1f} ms, longest {r['longest_ms']:.1f} ms, {100 * r['busy_frac']:.2f} % of a core\"
print(line)
"
  done
done
