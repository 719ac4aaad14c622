#!/bin/sh
# Copy the study race's small outputs from its run folder into this folder, and report.
# Usage: docs/results/study/collect.sh RUN_DIR [OUT]   (RUN_DIR: the race's DIR/NAME, e.g.
# /work/study/aesweep_results/study; OUT: where its outputs go, by default this folder;
# a racing search's too, e.g. docs/results/study_racing). Never checkpoints: the plan,
# each finished round's per-seed returns and metrics, the race so far, the summary,
# best.yaml and the report.
set -eu
run=$1
here=$(cd "${2:-$(dirname "$0")}" && pwd)
mkdir -p "$here/race/confirm/rounds"
cp "$run/spec.yaml" "$here/race/spec.yaml"
cp "$run/confirm/plan.json" "$here/race/confirm/plan.json"
for f in "$run"/confirm/rounds/round-*.json; do
    case "$f" in *.runs.json) continue ;; esac  # a round's lineup: rebuilt when it starts
    cp "$f" "$here/race/confirm/rounds/"
done
for d in "$run"/confirm/rounds/round-*/; do  # the runs of a round kept as each finished
    [ -d "$d" ] || continue
    # A finished round's file holds them all: keep its runs once, not twice.
    if [ -f "${d%/}.json" ]; then rm -rf "$here/race/confirm/rounds/$(basename "$d")"; continue; fi
    mkdir -p "$here/race/confirm/rounds/$(basename "$d")"
    cp "$d"*.json "$here/race/confirm/rounds/$(basename "$d")/" 2>/dev/null || true
done
for f in confirm.json summary.json best.yaml; do
    if [ -f "$run/$f" ]; then cp "$run/$f" "$here/race/$f"; fi
done
aesweep report "$here/race" --out "$here/report"
