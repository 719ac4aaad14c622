#!/bin/bash
# What the failpoints cost when off: one K = 16 AE trial (docs/results/faults/off_cost.yaml),
# pinned to core 1, run by the code of BASE (a commit without failpoints) and by this
# work tree, in alternating pairs (ORDER "base new", then "new base", to see the drift).
#   BASE=65f22a5 ORDER="base new" RUNS="1 2 3 4 5" bash benchmarks/failpoint_cost.sh
#   BASE=65f22a5 ORDER="new base" RUNS="6 7 8 9 10" bash benchmarks/failpoint_cost.sh
# Prints: which, run, wall_s, dqn_wall_s, ae_wall_s, agent_steps_per_s, result digest.
set -euo pipefail
repo=$(cd "$(dirname "$0")/.." && pwd)
base=/tmp/aesweep-base-${BASE:?name a commit without failpoints}
[ -d "$base" ] || git -C "$repo" worktree add -f "$base" "$BASE" > /dev/null
for i in ${RUNS:-1 2 3 4 5}; do
  for which in ${ORDER:-base new}; do
    if [ "$which" = base ]; then code=$base; else code=$repo; fi
    out=/tmp/aesweep-cost-$which-$i
    rm -rf "$out"
    (cd /tmp && PYTHONPATH=$code taskset -c 1 "$repo/.venv/bin/python" -m aesweep.cli trial \
      "$repo/docs/results/faults/off_cost.yaml" --out "$out" > /dev/null)
    "$repo/.venv/bin/python" -c "import json; from aesweep.fingerprint import result_digest; \
r = json.load(open('$out/result.json')); t = r['timing']; \
print('$which', $i, *(round(t[k], 2) for k in ('wall_s', 'dqn_wall_s', 'ae_wall_s')), \
round(t['agent_steps_per_s']), result_digest(r)[:12])"
  done
done
