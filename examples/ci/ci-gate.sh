#!/usr/bin/env bash
# The CI gate on tracking errors: run the committed baseline's suite (its seeds and
# scenarios) with this controller and robot, compare, and fail on a regression.
#
# It runs in the job's repository (a lab's controller repository), from the harness's own
# clone at the pinned tag, after the harness was installed from that clone (see
# github-actions.yml, gitlab-ci.yml):
#
#   CONTROLLER=id ROBOT=i-support BASELINE=baselines/standard/id--i-support \
#       bash .harness-src/examples/ci/ci-gate.sh
#
# Make the baseline once, on the reference version, and commit it:
#   harness run suite standard --controller id --robot i-support --seed 0 --seed 1 --seed 2 \
#       --out baselines/standard/id--i-support --no-plots
# The trained artifacts are cached in $HARNESS_CACHE_DIR (default ~/.cache/harness): keep
# that folder between CI jobs (see github-actions.yml, gitlab-ci.yml) and only the first
# job trains. Writes gate.md, gate.xml (JUnit; $JUNIT) and the new run ($OUT, gate-run)
# in the current directory. Exit codes: 0 no regression, 1 a case got worse, failed or
# went missing, 2 bad input.
set -euo pipefail

fail() {
  # Bad input is exit 2, as harness check's own; bash's ${VAR:?} would exit 1, which reads as a regression.
  echo "ci-gate.sh: error: $*" >&2
  exit 2
}
[ -n "${CONTROLLER:-}" ] || fail "set CONTROLLER (a controller name, see 'harness plugins')"
[ -n "${ROBOT:-}" ] || fail "set ROBOT (a robot name, see 'harness plugins')"
[ -n "${BASELINE:-}" ] || fail "set BASELINE (a committed run directory)"
command -v harness >/dev/null || fail "no 'harness' command on PATH: install the harness first"

OUT="${OUT:-gate-run}"
TOLERANCE="${TOLERANCE:-10%}"
TOLERANCE_MM="${TOLERANCE_MM:-0}"
rm -rf "$OUT"
harness check "$BASELINE" --controller "$CONTROLLER" --robot "$ROBOT" --out "$OUT" \
  --tolerance "$TOLERANCE" --tolerance-mm "$TOLERANCE_MM" --junit "${JUNIT:-gate.xml}" --quiet \
  | tee gate.md
