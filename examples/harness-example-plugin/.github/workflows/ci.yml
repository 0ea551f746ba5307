# The plugin's own CI: the harness from its git repository at a pinned tag (it is not on the
# package index), then this plugin, then the plugin's checks and tests.
# Set once, in this repository: Settings > Secrets and variables > Actions > Variables, a
# variable HARNESS_REPO holding the URL `git clone` takes for the harness's repository (a
# private one needs a read token in that URL: keep the whole URL in a secret and read it
# with ${{ secrets.HARNESS_REPO }} below instead).
name: ci
on: [push, pull_request]
defaults:
  run:
    shell: bash                 # bash -eo pipefail: any failing command fails its step
jobs:
  test:
    runs-on: ubuntu-latest
    env:
      HARNESS_REPO: ${{ vars.HARNESS_REPO }}
      HARNESS_REF: v0.8.0       # the harness release this plugin is tested against
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with: { python-version: "3.11" }
      - name: the harness, from its repository at HARNESS_REF
        run: |
          if [ -z "${HARNESS_REPO:-}" ]; then
            echo "error: HARNESS_REPO is not set: make it a repository variable, the harness's git URL" >&2
            exit 2
          fi
          rm -rf .harness-src
          git -c advice.detachedHead=false clone --quiet --depth 1 --branch "$HARNESS_REF" "$HARNESS_REPO" .harness-src
          python -m pip install -c .harness-src/constraints.txt ./.harness-src
      - name: the plugin (its dependency soft-robot-harness is the harness just installed)
        run: python -m pip install -c .harness-src/constraints.txt -e . pytest
      - name: the harness finds the plugin, and it conforms
        run: harness plugins check example-point-arm example-proportional gust example-p95 --robot example-point-arm
      - name: tests, the tracking errors gated on the committed baseline
        run: python -m pytest -q tests --harness-baseline baselines
