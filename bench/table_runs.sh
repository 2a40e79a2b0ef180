#!/usr/bin/env bash
# Tables C.1 and C.2 at the cpu preset, one task at a time, at low priority, through the step
# cache under OUT (rerun the same command after any interruption: finished steps are kept).
# Each task's JSON is copied to OUT/results/<study>-cpu-<task>.json as soon as it lands.
#
#   nice -n 19 bench/table_runs.sh OUT [POLICY ...]      # default: all four policies
#
# KINBI_SRC: a checkout to run (default: this one); it is brought to the commit of
# KINBI_REV (if set) before each task, so that a long run picks up committed fixes.
set -u
out=${1:?usage: table_runs.sh OUT [POLICY ...]}
shift
policies=("$@")
src=${KINBI_SRC:-$(cd "$(dirname "$0")/.." && pwd)}
python=${KINBI_PYTHON:-$src/.venv/bin/python}
mkdir -p "$out/results"
run() {  # study task
  if [ -n "${KINBI_REV:-}" ]; then git -C "$src" checkout -q --detach "$KINBI_REV"; fi
  local args=(experiment "$1" --preset cpu --out "$out" --tasks "$2")
  if [ ${#policies[@]} -gt 0 ]; then args+=(--policies "${policies[@]}"); fi
  echo "== $(date -u +%FT%TZ) $1 $2 ${policies[*]:-all}"
  if PYTHONPATH="$src" "$python" -m kinbi.cli "${args[@]}"; then
    cp "$out/$1.json" "$out/results/$1-cpu-$2.json"
  else
    echo "== $1 $2 failed (exit $?)"
  fi
}
for task in lift place_ball pick_place hinged_bin quad_insert transport handover_simple; do
  run sanity "$task"
done
for task in pick_place hinged_bin quad_insert; do
  run sample_efficiency "$task"
done
