#!/usr/bin/env bash
# The paper's experiments reproduced by one command, on the emulated rig:
#   1. the identification experiments on the rig and the MCMC identification of the shadow
#      (skipped with --no-identify: the shadow then runs the nominal parameters);
#   2. `teleop-robot paper`: simulator validity (Fig. 9), PSO against BF-PSO in gain space
#      (Figs. 10-12), Table 3 twice, the pressure drop (Figs. 13-14), the mass disturbance
#      (5.3), the slow and fast contact with the tuner on (5.4, 5.4.1), offline;
#   3. the slow and fast contact live through both stations over Zenoh (deploy/demo.sh), for
#      the force in the operator's hand and the passivity observer's energy (skipped with
#      --no-live).
# One markdown report, DIR/paper.md, with a PNG per figure and the paper's values beside ours.
#
# Usage: deploy/paper.sh [--out DIR] [--rig FILE] [--seed N] [--no-identify] [--no-live]
#   --out DIR      where everything goes (default out/paper-<date>)
#   --rig FILE     the emulated rig (deploy/rigs/); default: the built-in offsets
#   --seed N       seed of every run (default 1)
set -euo pipefail
cd "$(dirname "$0")/.."

out="out/paper-$(date +%Y%m%d-%H%M%S)"
rig=()
seed=1
identify=1
live=1
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out=$2; shift 2 ;;
    --rig) rig=(--rig "$2"); shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --no-identify) identify=0; shift ;;
    --no-live) live=0; shift ;;
    -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
done

cargo build --release -p teleop-robot -p teleop-operator --bins
bin=target/release
mkdir -p "$out"
start=$(date +%s)

shadow=()
if [ "$identify" = 1 ]; then
  echo "== identification experiments and MCMC identification of the shadow"
  "$bin/teleop-robot" experiment "${rig[@]}" --seed "$seed" --out "$out/exp"
  if "$bin/teleop-robot" identify --data "$out"/exp/*.csv --out "$out/id" --seed "$seed"; then
    shadow=(--shadow-params "$out/id/identified.toml")
  else
    echo "identification did not converge: the shadow runs the nominal parameters" >&2
  fi
fi

live_args=()
if [ "$live" = 1 ]; then
  for intent in contact-slow contact-fast; do
    echo "== $intent live through both stations"
    deploy/demo.sh --headless --intent "$intent" --duration-s 15 --out "$out/live-$intent" \
      > "$out/live-$intent.log" 2>&1 || { echo "the live $intent run failed: see $out/live-$intent.log" >&2; exit 1; }
    live_args+=(--live "$out/live-$intent")
  done
fi

echo "== the paper's experiments"
"$bin/teleop-robot" paper --out "$out" --seed "$seed" "${rig[@]}" "${shadow[@]}" "${live_args[@]}" >/dev/null
echo "report: $out/paper.md ($(( $(date +%s) - start )) s after the build)"
