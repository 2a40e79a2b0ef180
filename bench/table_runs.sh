#!/usr/bin/env bash
# Study parts (tables C.1 and C.2 at the cpu preset by default), one part at a time, at low priority, through the step
# cache under OUT (rerun the same command after any interruption: finished steps are kept).
# Each part's JSON is copied to OUT/results/<study>-<preset>-<name>.json as soon as it lands
# (`kinbi experiment report` merges the parts cell by cell).
#
#   nice -n 19 bench/table_runs.sh OUT                   # every task, all four policies
#   nice -n 19 bench/table_runs.sh OUT sanity:lift,place_ball:actionflow sanity:transport
#
# A part is STUDY[@PRESET]:TASK[,TASK...][:POLICY[,POLICY...][:SEED[,SEED...]]] (no preset:
# cpu; no policies: all four, also written as an empty field; no seeds: all); its JSON is
# named after its study, preset, tasks, then its policies and seeds (`-seeds0`), so that the
# part with every seed sorts after it and wins in the report. The long
# runs of the budget preset and the recipe study, one after the other:
#
#   nice -n 19 bench/table_runs.sh OUT recipe:lift recipe:handover_simple \
#       sanity@budget:lift,handover_simple,place_ball::0 recipe:transport \
#       sanity@budget:pick_place,hinged_bin,quad_insert,transport \
#       sanity@budget:lift,handover_simple,place_ball sample_efficiency@budget:pick_place
# KINBI_WORKERS: models trained at a time
# (default 2). KINBI_SRC: a checkout to run (default: this one); it is brought to the commit
# of KINBI_REV (if set) before each part, so that a long run picks up committed fixes.
set -u
# Under the kernel's autogroup scheduling (a session started by setsid or a terminal is its
# own group) `nice` only ranks processes within their group; lower the group too, so that
# the run yields the CPU to interactive work (Linux; ignored where not allowed).
echo 19 2>/dev/null > /proc/self/autogroup || true
out=${1:?usage: table_runs.sh OUT [STUDY:TASK[,TASK...][:POLICY,...] ...]}
shift
parts=("$@")
if [ ${#parts[@]} -eq 0 ]; then
  for task in lift place_ball pick_place hinged_bin quad_insert transport handover_simple; do
    parts+=("sanity:$task")
  done
  for task in pick_place hinged_bin quad_insert; do parts+=("sample_efficiency:$task"); done
fi
src=${KINBI_SRC:-$(cd "$(dirname "$0")/.." && pwd)}
python=${KINBI_PYTHON:-$src/.venv/bin/python}
mkdir -p "$out/results"
out=$(cd "$out" && pwd)
# run from the checkout: `python -m` puts the working directory ahead of PYTHONPATH on
# sys.path, so from anywhere else another checkout's kinbi (an editable install's) could run
cd "$src" || exit 1
for part in "${parts[@]}"; do
  IFS=: read -r study tasks policies seeds <<<"$part"
  preset=cpu
  if [[ $study == *@* ]]; then preset=${study#*@}; study=${study%@*}; fi
  if [ -n "${KINBI_REV:-}" ]; then git -C "$src" checkout -q --detach "$KINBI_REV"; fi
  args=(experiment "$study" --preset "$preset" --out "$out" --workers "${KINBI_WORKERS:-2}"
        --tasks ${tasks//,/ })
  name=$preset-${tasks//,/-}
  if [ -n "$policies" ]; then args+=(--policies ${policies//,/ }); name+=-${policies//,/-}; fi
  if [ -n "$seeds" ]; then args+=(--seeds ${seeds//,/ }); name+=-seeds${seeds//,/-}; fi
  echo "== $(date -u +%FT%TZ) $study ($preset) $tasks ${policies:-all} seeds ${seeds:-all}"
  if PYTHONPATH="$src" "$python" -m kinbi.cli "${args[@]}"; then
    cp "$out/$study.json" "$out/results/$study-$name.json"
  else
    echo "== $study $tasks failed (exit $?)"
  fi
done
