#!/usr/bin/env bash
# A Ray cluster on one machine: a head node and N worker nodes (separate raylets).
#
#   cluster/local-cluster.sh start [N] [CPUS_PER_NODE]   # default: 1 worker, 1 CPU each
#   cluster/local-cluster.sh stop
#
# Then: aesweep run search_spaces/smoke.yaml --address 127.0.0.1:6380
set -euo pipefail
RAY=${RAY:-$(dirname "$0")/../.venv/bin/ray}
PORT=${PORT:-6380}
DASHBOARD_PORT=${DASHBOARD_PORT:-8266}
TEMP=${TEMP_DIR:-/tmp/aesweep-local-cluster}
export RAY_USAGE_STATS_ENABLED=0 RAY_AUTH_MODE=token

case "${1:-}" in
  start)
    workers=${2:-1}
    cpus=${3:-1}
    "$RAY" start --head --port="$PORT" --num-cpus="$cpus" --temp-dir="$TEMP" \
      --include-dashboard=true --dashboard-host=127.0.0.1 --dashboard-port="$DASHBOARD_PORT" \
      --disable-usage-stats >/dev/null
    for _ in $(seq "$workers"); do
      # Each worker is its own raylet; --min/--max-worker-port ranges must not overlap.
      "$RAY" start --address="127.0.0.1:$PORT" --num-cpus="$cpus" --disable-usage-stats >/dev/null
    done
    echo "head at 127.0.0.1:$PORT with $workers worker node(s); dashboard http://127.0.0.1:$DASHBOARD_PORT"
    echo "token: $("$RAY" get-auth-token 2>/dev/null || cat ~/.ray/auth_token)"
    ;;
  stop)
    "$RAY" stop --force >/dev/null
    echo "stopped"
    ;;
  *)
    echo "usage: $0 start [WORKERS] [CPUS_PER_NODE] | stop" >&2
    exit 2
    ;;
esac
