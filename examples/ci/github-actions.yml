# .github/workflows/tracking-gate.yml: fail a pull request whose controller tracks worse.
name: tracking-gate
on: [pull_request]
jobs:
  gate:
    runs-on: ubuntu-latest
    env:
      HARNESS_CACHE_DIR: ${{ github.workspace }}/.harness-cache
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with: { python-version: "3.11" }
      - name: trained artifacts (only the first job trains)
        uses: actions/cache@v4
        with:
          path: .harness-cache
          key: harness-${{ hashFiles('pyproject.toml', 'constraints.txt') }}
      - name: install (torch pinned to its CPU build by constraints.txt)
        run: pip install -c constraints.txt soft-robot-harness
      - name: gate
        run: CONTROLLER=id ROBOT=i-support BASELINE=baselines/standard/id--i-support bash examples/ci/ci-gate.sh
      - name: the comparison on the job page
        if: always()
        run: cat gate.md >> "$GITHUB_STEP_SUMMARY"
      - uses: actions/upload-artifact@v4
        if: always()
        with: { name: tracking-gate, path: "gate.md\ngate.xml\ngate-run" }
