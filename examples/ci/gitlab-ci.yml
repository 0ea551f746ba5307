# .gitlab-ci.yml: fail a merge request whose controller tracks worse.
tracking-gate:
  image: python:3.11
  variables:
    HARNESS_CACHE_DIR: "$CI_PROJECT_DIR/.harness-cache"
    CONTROLLER: id
    ROBOT: i-support
    BASELINE: baselines/standard/id--i-support
  cache:
    key: harness-artifacts
    paths: [.harness-cache/]      # trained artifacts: only the first pipeline trains
  script:
    - pip install -c constraints.txt soft-robot-harness
    - bash examples/ci/ci-gate.sh
  artifacts:
    when: always
    paths: [gate.md, gate.xml, gate-run/]
    reports:
      junit: gate.xml             # one test case per suite case in the merge request
