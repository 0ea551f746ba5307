# .gitlab-ci.yml in a lab's controller repository: fail a merge request whose controller
# tracks worse than the baseline committed there.
#
# The harness is not on the package index: the job clones the harness's git repository at a
# pinned tag, installs it with that tag's constraints.txt (torch==2.13.0) and runs that
# tag's ci-gate.sh. From the public PyPI that torch brings CUDA libraries (several GB):
# for a CPU-only job add PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu to the
# variables below (docs/reports.md, the gate in another repository's CI).
# Set once, in this project: Settings > CI/CD > Variables, a variable HARNESS_REPO holding
# the URL `git clone` takes for the harness's repository (a private one on the same GitLab
# can be read with the job's token: https://gitlab-ci-token:${CI_JOB_TOKEN}@ before its host).
tracking-gate:
  image: python:3.11
  variables:
    HARNESS_REF: v0.8.0         # the harness's release tag; bump it to upgrade
    HARNESS_CACHE_DIR: "$CI_PROJECT_DIR/.harness-cache"
    CONTROLLER: id
    ROBOT: i-support
    BASELINE: baselines/standard/id--i-support
    PIP_ROOT_USER_ACTION: ignore  # the image's pip runs as root: no warning about it
  cache:
    key: harness-$HARNESS_REF
    paths: [.harness-cache/]    # trained artifacts: only the first pipeline trains
  script:
    - |
      if [ -z "${HARNESS_REPO:-}" ]; then
        echo "error: HARNESS_REPO is not set: make it a CI/CD variable, the harness's git URL" >&2
        exit 2
      fi
    - rm -rf .harness-src
    - git -c advice.detachedHead=false clone --quiet --depth 1 --branch "$HARNESS_REF" "$HARNESS_REPO" .harness-src
    - python -m pip install -c .harness-src/constraints.txt ./.harness-src
    - bash .harness-src/examples/ci/ci-gate.sh
  artifacts:
    when: always
    paths: [gate.md, gate.xml, gate-run/]
    reports:
      junit: gate.xml           # one test case per suite case in the merge request
