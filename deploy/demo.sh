#!/usr/bin/env bash
# The loopback demo: both stations on this host over Zenoh (tcp/127.0.0.1), the robot on the
# emulated rig with the live BF-PSO tuner, the operator on the simulated PHANTOM whose hand
# follows a scripted intent (headless: logs, JSON lines and a per-tick trace CSV). Builds first;
# stops both on its own or on Ctrl-C.
#
#   deploy/demo.sh [--intent sine|contact-slow|contact-fast|hold] [--duration-s S] [--port P]
set -euo pipefail
cd "$(dirname "$0")/.."

script=sine
duration=20
port=17447
while [ $# -gt 0 ]; do
  case "$1" in
    --intent|--script) script=$2; shift 2 ;;
    --duration-s) duration=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
done
case "$script" in contact-*) scenario=(--scenario "$script") ;; *) scenario=() ;; esac

cargo build --release -p teleop-robot -p teleop-operator --bins
out=${DEMO_OUT:-out/demo-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$out"
bin=${CARGO_TARGET_DIR:-target}/release

robot_pid=""; op_pid=""
cleanup() {
  for p in $op_pid $robot_pid; do kill -TERM "$p" 2>/dev/null || true; done
  for p in $op_pid $robot_pid; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT INT TERM

"$bin/teleop-robot" run --zenoh deploy/zenoh/loopback-robot.json5 --listen "tcp/127.0.0.1:$port" \
  "${scenario[@]}" --record "$out/robot.mcap" >"$out/robot.jsonl" 2>"$out/robot.log" &
robot_pid=$!
"$bin/teleop-operator" run --zenoh deploy/zenoh/loopback-operator.json5 --connect "tcp/127.0.0.1:$port" \
  --headless --intent "$script" --duration-s "$duration" --trace-csv "$out/operator-trace.csv" \
  --record "$out/operator.mcap" \
  >"$out/operator.jsonl" 2>"$out/operator.log" &
op_pid=$!
echo "robot pid $robot_pid, operator pid $op_pid; running '$script' for $duration s (Ctrl-C stops both)"
tail -n +1 -f "$out/operator.log" --pid "$op_pid" | grep --line-buffered -E "status|WARN|ERROR" || true
wait "$op_pid" || true
op_pid=""
kill -TERM "$robot_pid" 2>/dev/null || true
wait "$robot_pid" || true
robot_pid=""
echo
echo "== switches of the intelligent controller (robot):"
grep '"event":"tuning"' "$out/robot.jsonl" | grep -E '"outcome":"(Switched|RolledBack)"' || echo "(none)"
echo "== safety transitions (robot):"
grep '"event":"safety"' "$out/robot.jsonl" || true
echo "== summaries:"
grep '"event":"summary"' "$out/robot.jsonl" "$out/operator.jsonl" || true
"$bin/teleop-robot" export "$out/robot.mcap" --out "$out/csv/robot" >/dev/null || echo "exporting robot.mcap failed" >&2
"$bin/teleop-robot" export "$out/operator.mcap" --out "$out/csv/operator" >/dev/null || echo "exporting operator.mcap failed" >&2
echo
echo "recordings (MCAP, open them in Foxglove): $out/robot.mcap $out/operator.mcap"
echo "CSV export of every topic: $out/csv/{robot,operator}/"
echo "event streams (JSON lines), the operator's per-tick trace (operator-trace.csv) and logs: $out/"
