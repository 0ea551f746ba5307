# The plugin's own CI: the harness from its git repository at a pinned tag (it is not on the
# package index), then this plugin, then the plugin's checks and tests.
# Set once, in this project: Settings > CI/CD > Variables, a variable HARNESS_REPO holding
# the URL `git clone` takes for the harness's repository (a private one on the same GitLab
# can be read with the job's token: https://gitlab-ci-token:${CI_JOB_TOKEN}@ before its host).
test:
  image: python:3.11
  variables:
    HARNESS_REF: v0.8.0         # the harness release this plugin is tested against
    PIP_ROOT_USER_ACTION: ignore  # the image's pip runs as root: no warning about it
  script:
    - |
      if [ -z "${HARNESS_REPO:-}" ]; then
        echo "error: HARNESS_REPO is not set: make it a CI/CD variable, the harness's git URL" >&2
        exit 2
      fi
    - rm -rf .harness-src
    - git -c advice.detachedHead=false clone --quiet --depth 1 --branch "$HARNESS_REF" "$HARNESS_REPO" .harness-src
    - python -m pip install -c .harness-src/constraints.txt ./.harness-src
    # the plugin: its dependency soft-robot-harness is the harness just installed
    - python -m pip install -c .harness-src/constraints.txt -e . pytest
    - harness plugins check example-point-arm example-proportional gust example-p95 --robot example-point-arm
    - python -m pytest -q tests --harness-baseline baselines  # the tracking errors gated on the baseline
