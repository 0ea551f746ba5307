#!/usr/bin/env bash
# The CI gate on tracking errors: run the committed baseline's suite (its seeds and
# scenarios) with this controller and robot, compare, and fail on a regression.
#
#   CONTROLLER=id ROBOT=i-support BASELINE=baselines/standard/id--i-support bash examples/ci/ci-gate.sh
#
# Make the baseline once, on the reference version, and commit it:
#   harness run suite standard --controller id --robot i-support --seed 0 --seed 1 --seed 2 \
#       --out baselines/standard/id--i-support --no-plots
# The trained artifacts are cached in $HARNESS_CACHE_DIR (default ~/.cache/harness): keep
# that folder between CI jobs (see github-actions.yml, gitlab-ci.yml) and only the first
# job trains. Exit codes: 0 no regression, 1 a case got worse, failed or went missing,
# 2 bad input.
set -euo pipefail
: "${CONTROLLER:?set CONTROLLER}" "${ROBOT:?set ROBOT}" "${BASELINE:?set BASELINE (a committed run directory)}"
OUT="${OUT:-gate-run}"
TOLERANCE="${TOLERANCE:-10%}"
TOLERANCE_MM="${TOLERANCE_MM:-0}"
rm -rf "$OUT"
harness check "$BASELINE" --controller "$CONTROLLER" --robot "$ROBOT" --out "$OUT" \
  --tolerance "$TOLERANCE" --tolerance-mm "$TOLERANCE_MM" --junit "${JUNIT:-gate.xml}" --quiet \
  | tee gate.md
