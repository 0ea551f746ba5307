# .github/workflows/tracking-gate.yml in a lab's controller repository: fail a pull request
# whose controller tracks worse than the baseline committed there.
#
# The harness is not on the package index: the job clones the harness's git repository at a
# pinned tag, installs it with that tag's constraints.txt (torch==2.13.0) and runs that
# tag's ci-gate.sh. From the public PyPI that torch brings CUDA libraries (several GB):
# for a CPU-only job add PIP_EXTRA_INDEX_URL=https://download.pytorch.org/whl/cpu to the
# variables below (docs/reports.md, the gate in another repository's CI).
# Set once, in this repository: Settings > Secrets and variables > Actions > Variables, a
# variable HARNESS_REPO holding the URL `git clone` takes for the harness's repository (a
# private one needs a read token in that URL: keep the whole URL in a secret and read it
# with ${{ secrets.HARNESS_REPO }} below instead).
name: tracking-gate
on: [pull_request]
defaults:
  run:
    shell: bash                 # bash -eo pipefail: any failing command fails its step
jobs:
  gate:
    runs-on: ubuntu-latest
    env:
      HARNESS_REPO: ${{ vars.HARNESS_REPO }}
      HARNESS_REF: v0.8.0       # the harness's release tag; bump it to upgrade
      HARNESS_CACHE_DIR: ${{ github.workspace }}/.harness-cache
      CONTROLLER: id
      ROBOT: i-support
      BASELINE: baselines/standard/id--i-support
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
      - name: trained artifacts (only the first job trains)
        uses: actions/cache@v4
        with:
          path: .harness-cache
          # A cache entry never changes once saved: a new key per run keeps what this run
          # trained, and the restore key brings back the latest entry of this harness tag.
          key: harness-${{ env.HARNESS_REF }}-${{ github.run_id }}
          restore-keys: harness-${{ env.HARNESS_REF }}-
      - name: gate
        run: bash .harness-src/examples/ci/ci-gate.sh
      - name: the comparison on the job page
        if: always()
        run: cat gate.md >> "$GITHUB_STEP_SUMMARY"
      - uses: actions/upload-artifact@v4
        if: always()
        with: { name: tracking-gate, path: "gate.md\ngate.xml\ngate-run" }
