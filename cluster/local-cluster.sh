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
    # Token auth: a fresh HOME has no token yet, and `ray start` will not make one.
    "$RAY" get-auth-token --generate >/dev/null 2>&1 || true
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
    # Only this cluster: the processes naming its temp dir or its head's port, and their
    # children (`ray stop` would stop every Ray on the machine, another user's too).
    "$(dirname "$RAY")/python" - "$TEMP" "$PORT" <<'PY'
import os, signal, sys, time
from pathlib import Path

temp, port = sys.argv[1].rstrip("/").encode(), sys.argv[2]
# Its temp dir (as a whole path), its head's port, a node's address of it; not a client
# such as `aesweep run --address 127.0.0.1:6380`, which is no part of the cluster.
markers = (
    temp + b"/",
    temp + b" ",
    f"--port={port} ".encode(),
    f"=127.0.0.1:{port} ".encode(),
)


def cluster() -> set[int]:
    parents, roots = {}, set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ") + b" "
        except OSError:
            continue
        pid = int(entry.name)
        parents[pid] = int(stat.rsplit(")", 1)[1].split()[1])
        if any(m in cmdline for m in markers):
            roots.add(pid)
    found = set(roots)
    while children := {p for p, pp in parents.items() if pp in found} - found:
        found |= children  # Ray's agents rename themselves: only their parents show it
    return found


stopped = len(cluster())
for sig in (signal.SIGTERM, signal.SIGKILL):
    for pid in cluster():
        try:
            os.kill(pid, sig)
        except OSError:
            pass
    deadline = time.time() + 5
    while cluster() and time.time() < deadline:
        time.sleep(0.2)
print(f"stopped {stopped} process(es) of the cluster in {sys.argv[1]}")
PY
    ;;
  *)
    echo "usage: $0 start [WORKERS] [CPUS_PER_NODE] | stop" >&2
    exit 2
    ;;
esac
