#!/usr/bin/env bash
# Reproduce the committed study by the code that made it: round 1's baseline, its first two
# seeds, 1000 episodes, every per-seed number compared with docs/results/study/race.
#
#   sh docs/results/study/reproduce.sh            # from the repository, after `make install`
#
# The round's runs record their code (source fingerprint 36da2a161d61…: commit 28cbcfd,
# the code session 11 re-ran round 1's baseline under and found the same); later commits
# compute other numbers on purpose (docs/benchmarks.md, session 17), so this checks that
# commit out in a temporary worktree and runs it with this checkout's .venv (the same
# library versions the round records). About 7 minutes on one core.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
repo=$(git -C "$here" rev-parse --show-toplevel)
commit=${STUDY_COMMIT:-28cbcfd}
python=${PYTHON:-$repo/.venv/bin/python}
work=$(mktemp -d /tmp/aesweep-study-XXXXXX)
trap 'git -C "$repo" worktree remove --force "$work/code" 2>/dev/null' EXIT  # (keeps $work/out)
git -C "$repo" worktree add -q --detach "$work/code" "$commit"
round="$here/race/confirm/rounds/round-0.json"
"$python" -c "
import json, sys, yaml
run = json.load(open(sys.argv[1]))['runs']['baseline-0']
yaml.safe_dump({**run['config'], 'seeds': 2}, open(sys.argv[2], 'w'), sort_keys=False)
" "$round" "$work/baseline.yaml"
# From the worktree's code, not this checkout's (PYTHONPATH comes before the editable install).
(cd "$work" && PYTHONPATH="$work/code" "$python" -m aesweep.cli trial baseline.yaml --out out)
"$python" -c "
import json, sys
stored = json.load(open(sys.argv[1]))['runs']['baseline-0']
again = json.load(open(sys.argv[2]))
assert again['seeds'] == stored['seeds'][:2], (again['seeds'], stored['seeds'][:2])
per_seed = dict(again['per_seed'])
# A round keeps per-episode returns to 2 decimals (aesweep.confirm.RETURN_DIGITS), the
# metrics exact: compare the returns as the round keeps them.
per_seed['returns'] = [[round(float(v), 2) for v in r] for r in per_seed['returns']]
differ = [k for k, v in stored['per_seed'].items() if per_seed.get(k) != v[:2]]
print('AUC per seed, stored:', stored['per_seed']['auc'][:2])
print('AUC per seed, again: ', again['per_seed']['auc'])
print('every per-seed number the same' if not differ else f'DIFFERENT: {differ}')
print('the run:', sys.argv[2])
sys.exit(1 if differ else 0)
" "$round" "$work/out/result.json"
