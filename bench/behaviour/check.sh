#!/usr/bin/env bash
# Does a refactor change behaviour? The ci-preset studies (sanity, invariance, recipe,
# sample_efficiency) and a tiny training and evaluation of every policy kind, run from two
# commits, fingerprinted (step keys, weights, datasets' arrays, rollouts' action hashes and
# outcomes: bench/behaviour/fingerprint.py) and compared; the checkpoints the first commit
# wrote are also evaluated by the second.
#
#   bench/behaviour/check.sh BEFORE AFTER [WORKDIR]    # two commits (or branches)
#
# Prints "studies: same", "kinds: same" and "old checkpoints: same rollouts" when nothing
# changed (exit 0), else the differing entries (exit 1). About 5 minutes on 2 cores.
set -u
repo=$(cd "$(dirname "$0")/../.." && pwd)
before=${1:?usage: check.sh BEFORE AFTER [WORKDIR]}; after=${2:?usage: check.sh BEFORE AFTER [WORKDIR]}
work=${3:-$(mktemp -d /tmp/kinbi-behaviour.XXXXXX)}
py=${KINBI_PYTHON:-$repo/.venv/bin/python}
here=$repo/bench/behaviour
mkdir -p "$work"

run() {  # run REV NAME: both parts from a worktree of REV into $work/NAME
  local rev=$1 name=$2 src=$work/src-$2
  git -C "$repo" worktree add -q --detach "$src" "$rev" || return 1
  for study in sanity invariance recipe sample_efficiency; do
    (cd "$src" && PYTHONPATH=$src nice -n 5 "$py" -m kinbi.cli experiment $study --preset ci \
      --out "$work/$name" --workers 2 > "$work/$name.$study.log" 2>&1) || echo "$name: $study failed"
  done
  local data; data=$(ls -d "$work/$name"/steps/collect-*/demos.hdf5 | head -1)
  mkdir -p "$work/$name-kinds"
  for kind in dp fm actionflow noipa; do
    (cd "$src" && PYTHONPATH=$src nice -n 5 "$py" -m kinbi.cli train --dataset "$data" \
      --out "$work/$name-kinds/$kind" --policy $kind --epochs 2 --batch-size 16 --d-emb 32 \
      --layers 2 --log none > "$work/$name-kinds/$kind.train.log" 2>&1) || echo "$name: $kind train failed"
    (cd "$src" && PYTHONPATH=$src nice -n 5 "$py" -m kinbi.cli eval --checkpoint \
      "$work/$name-kinds/$kind" --task lift --episodes 2 --seed 100000 \
      --json "$work/$name-kinds/$kind.eval.json" > "$work/$name-kinds/$kind.eval.log" 2>&1) \
      || echo "$name: $kind eval failed"
  done
}

run "$before" before
run "$after" after
mkdir -p "$work/old"
for kind in dp fm actionflow noipa; do  # the first commit's checkpoints, the second's code
  (cd "$work/src-after" && PYTHONPATH=$work/src-after nice -n 5 "$py" -m kinbi.cli eval \
    --checkpoint "$work/before-kinds/$kind" --task lift --episodes 2 --seed 100000 \
    --json "$work/old/$kind.eval.json" > "$work/old/$kind.log" 2>&1) || echo "old $kind eval failed"
done
for name in before before-kinds after after-kinds old; do
  "$py" "$here/fingerprint.py" "$work/$name" > "$work/$name.fingerprint"
done
git -C "$repo" worktree remove --force "$work/src-before"
git -C "$repo" worktree remove --force "$work/src-after"
status=0
diff "$work/before.fingerprint" "$work/after.fingerprint" && echo "studies: same" || status=1
diff "$work/before-kinds.fingerprint" "$work/after-kinds.fingerprint" && echo "kinds: same" || status=1
"$py" - "$work/before-kinds.fingerprint" "$work/old.fingerprint" <<'PY' && echo "old checkpoints: same rollouts" || status=1
import json, sys
a = {k: v for k, v in json.load(open(sys.argv[1])).items() if k.endswith(".eval.json")}
b = json.load(open(sys.argv[2]))
if a != b or len(b) != 4:
    sys.exit(f"old checkpoints differ: {sorted(k for k in a if a[k] != b.get(k))}")
PY
echo "(outputs in $work)"
exit $status
