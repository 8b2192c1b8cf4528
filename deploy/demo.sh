#!/usr/bin/env bash
# The loopback demo: both stations on this host over Zenoh (tcp/127.0.0.1, no scouting), the
# robot on the emulated rig with the live BF-PSO tuner and intelligent switch, the operator
# on the simulated PHANTOM whose hand follows a scripted intent. Default run (60 s): the
# paper's slow contact with the test ball, then its pressure-drop test (0.5 Hz sine, supply
# to 50 % at 30 s) with the tuner on — deploy/demo/intent.toml and deploy/demo/rig.toml.
#
# Shows the operator's terminal UI when run in a terminal (q or Ctrl-C ends the run early),
# logs with --headless (or when stdout is not a terminal). Both stations record (MCAP); at the
# end the demo exports CSV, renders the report (PNG plots + summary.txt) and prints where
# everything is. Builds first (release); needs only the Rust toolchain.
#
#   deploy/demo.sh [--headless] [--intent NAME|FILE] [--scenario NAME|FILE] [--duration-s S]
#                  [--port P] [--no-tuner] [--algo bfpso|pso|bfo]
#
#   --intent     operator hand intent: deploy/demo/intent.toml (default), or a built-in
#                (sine, contact-slow, contact-fast, hold) or another intent file
#   --scenario   robot rig scenario (ball, supply drop): deploy/demo/rig.toml by default with
#                the default intent; the intent's name for contact-*; free space otherwise
#   --out DIR    where recordings and the report go (default out/demo-<date>)
#   --algo NAME  the live tuner's optimiser (default bfpso, the station file's)
set -euo pipefail
cd "$(dirname "$0")/.."

intent=deploy/demo/intent.toml
scenario=""
duration=60
port=17447
headless=0
tuner=()
out=""
algo=""
while [ $# -gt 0 ]; do
  case "$1" in
    --intent|--script) intent=$2; shift 2 ;;
    --scenario) scenario=$2; shift 2 ;;
    --duration-s) duration=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --headless) headless=1; shift ;;
    --no-tuner) tuner=(--no-tuner); shift ;;
    --algo) algo=$2; shift 2 ;;
    -h|--help) sed -n '2,21p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [ -z "$scenario" ]; then
  case "$intent" in
    deploy/demo/intent.toml) scenario=deploy/demo/rig.toml ;;
    contact-*) scenario=$intent ;;
  esac
fi
scenario_args=()
[ -n "$scenario" ] && scenario_args=(--scenario "$scenario")
[ -t 1 ] || headless=1

cargo build --release -p teleop-robot -p teleop-operator --bins
out=${out:-${DEMO_OUT:-out/demo-$(date +%Y%m%d-%H%M%S)}}
mkdir -p "$out"
bin=${CARGO_TARGET_DIR:-target}/release
if [ -n "$algo" ]; then
  printf '# written by deploy/demo.sh --algo\n[tuner]\nalgo = "%s"\n' "$algo" > "$out/robot.toml"
  tuner+=(--config "$out/robot.toml")
fi

robot_pid=""; op_pid=""; tail_pid=""
stop_all() {
  for p in $op_pid $robot_pid; do kill -TERM "$p" 2>/dev/null || true; done
  for p in $op_pid $robot_pid; do wait "$p" 2>/dev/null || true; done
  op_pid=""; robot_pid=""
  [ -n "$tail_pid" ] && kill "$tail_pid" 2>/dev/null || true
}
# Ctrl-C (headless; with the UI, Ctrl-C is a key the UI handles): stop both stations, then
# still export and report what was recorded. On any exit, nothing is left running.
interrupted=0
trap 'interrupted=1; stop_all' INT TERM
trap stop_all EXIT

"$bin/teleop-robot" run --zenoh deploy/zenoh/loopback-robot.json5 --listen "tcp/127.0.0.1:$port" \
  "${scenario_args[@]}" "${tuner[@]}" --record "$out/robot.mcap" \
  >"$out/robot.jsonl" 2>"$out/robot.log" &
robot_pid=$!
op_args=(run --zenoh deploy/zenoh/loopback-operator.json5 --connect "tcp/127.0.0.1:$port"
  --intent "$intent" --duration-s "$duration" --record "$out/operator.mcap")
echo "robot pid $robot_pid; intent $intent, rig ${scenario:-free space}, $duration s; output in $out/"
if [ "$headless" = 1 ]; then
  "$bin/teleop-operator" "${op_args[@]}" --headless --trace-csv "$out/operator-trace.csv" \
    >"$out/operator.jsonl" 2>"$out/operator.log" &
  op_pid=$!
  echo "operator pid $op_pid (headless; Ctrl-C stops both)"
  tail -n +1 -f "$out/operator.log" --pid "$op_pid" | grep --line-buffered -E "status|WARN|ERROR" &
  tail_pid=$!
  wait "$op_pid" 2>/dev/null || true
else
  # The UI owns the terminal; the operator's logs go to a file. --enabled: the scripted
  # deadman alone arms the robot (press s to stop it, a to re-enable, q to quit).
  "$bin/teleop-operator" "${op_args[@]}" --enabled --log-file "$out/operator.log" || true
fi
op_pid=""
stop_all
trap - INT TERM
[ "$interrupted" = 1 ] && echo "interrupted: both stations stopped; reporting what was recorded"

echo
echo "== safety transitions (robot):"
grep '"event":"safety"' "$out/robot.jsonl" || echo "(none)"
echo "== summaries:"
grep -h '"event":"summary"' "$out/robot.jsonl" "$out/operator.jsonl" 2>/dev/null || true
"$bin/teleop-robot" export "$out/robot.mcap" --out "$out/csv/robot" >/dev/null || echo "exporting robot.mcap failed" >&2
"$bin/teleop-robot" export "$out/operator.mcap" --out "$out/csv/operator" >/dev/null || echo "exporting operator.mcap failed" >&2
echo
"$bin/teleop-robot" report "$out/robot.mcap" "$out/operator.mcap" --out "$out/report" \
  || echo "the report failed (see above)" >&2
echo
echo "recordings (MCAP, open them in Foxglove): $out/robot.mcap $out/operator.mcap"
echo "report: $out/report/ (summary.txt and the PNG plots)"
echo "CSV export of every topic: $out/csv/{robot,operator}/"
echo "event streams (JSON lines) and logs: $out/"
