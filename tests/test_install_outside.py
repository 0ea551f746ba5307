"""The CI examples, run as another repository's CI runs them: the harness cloned from its own
git repository at the pinned tag into a job directory outside this checkout, installed into
an empty virtual environment from the package registry, then the tracking gate (a lab's
controller repository) or a plugin's tests (the plugin template).

The shell steps come from the example files themselves (``run:`` steps of a GitHub
workflow, ``script:`` of a GitLab job), so the examples and this test cannot drift; the
runner's own actions (checkout, setup-python, cache, upload) are what the test sets up by
hand: the job's files, a virtual environment first on PATH.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest

import harness

ROOT = Path(__file__).resolve().parents[1]
CI = ROOT / "examples" / "ci"
TEMPLATE = ROOT / "examples" / "harness-example-plugin"
GATE_FILES = {"github": CI / "github-actions.yml", "gitlab": CI / "gitlab-ci.yml"}
PLUGIN_FILES = {"github": TEMPLATE / ".github" / "workflows" / "ci.yml", "gitlab": TEMPLATE / ".gitlab-ci.yml"}
# A fresh install builds the harness and unpacks torch and its stack: minutes on a busy machine.
INSTALL_TIMEOUT_S = 1800

# A controller that needs no training and a one-case suite keep the gate's two runs short;
# the examples' own CONTROLLER and BASELINE (a trained `id`) are the job variables replaced.
TINY_SUITE = """\
[suite]
name = "ci-tiny"
description = "one small circle, one lap"
seeds = [0]
scenarios = ["nominal"]
lead_in_s = 1.0

[[cases]]
trajectory = "circle-v1"
params = { laps = 1, points_per_lap = 40 }
"""
GATE_VARIABLES = {"CONTROLLER": "static-inverse", "ROBOT": "i-support", "BASELINE": "baselines/ci-tiny/static-inverse"}


# --- the example files: a block-style YAML subset, all these files use --------------------


def _strip_comment(text: str) -> str:
    quote = ""
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or text[i - 1] in " \t"):
            return text[:i].rstrip()
    return text.rstrip()


def _scalar(text: str) -> str:
    text = _strip_comment(text).strip()
    if text.startswith('"'):
        return json.loads(text)
    if text.startswith("'"):
        return text[1:-1].replace("''", "'")
    return text  # plain scalars and flow collections ({ ... }, [ ... ]) stay as written


_KEY = re.compile(r"([A-Za-z0-9_.-]+):(?:\s+|$)")


class _Yaml:
    """Block mappings, block sequences and ``|`` literals; enough for CI files, and it
    raises on anything else rather than guess."""

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.i = 0

    def _next(self) -> tuple[int, str] | None:
        while self.i < len(self.lines):
            line = self.lines[self.i]
            if line.strip() and not line.lstrip().startswith("#"):
                return len(line) - len(line.lstrip()), line.strip()
            self.i += 1
        return None

    def node(self, indent: int):
        nxt = self._next()
        assert nxt is not None and nxt[0] >= indent, f"line {self.i + 1}: expected a block"
        return self._seq(nxt[0]) if nxt[1].startswith("- ") else self._map(nxt[0])

    def _literal(self, parent: int) -> str:
        self.i += 1
        block: list[str] = []
        while self.i < len(self.lines):
            line = self.lines[self.i]
            if line.strip() and len(line) - len(line.lstrip()) <= parent:
                break
            block.append(line)
            self.i += 1
        while block and not block[-1].strip():
            block.pop()
        cut = min(len(b) - len(b.lstrip()) for b in block if b.strip())
        return "\n".join(b[cut:] for b in block) + "\n"

    def _seq(self, indent: int) -> list:
        out: list = []
        while (nxt := self._next()) is not None and nxt[0] == indent and nxt[1].startswith("- "):
            rest = nxt[1][2:].strip()
            if rest == "|":
                out.append(self._literal(indent))
            elif _KEY.match(rest):  # "- key: value" opens a mapping two columns in
                self.lines[self.i] = " " * (indent + 2) + rest
                out.append(self._map(indent + 2))
            else:
                out.append(_scalar(rest))
                self.i += 1
        return out

    def _map(self, indent: int) -> dict:
        out: dict = {}
        while (nxt := self._next()) is not None and nxt[0] == indent and not nxt[1].startswith("- "):
            m = _KEY.match(nxt[1])
            assert m, f"line {self.i + 1}: not a 'key: value' line: {nxt[1]!r}"
            rest = _strip_comment(nxt[1][m.end() :])
            if rest == "|":
                out[m.group(1)] = self._literal(indent)
            elif rest:
                out[m.group(1)] = _scalar(rest)
                self.i += 1
            else:
                self.i += 1
                out[m.group(1)] = self.node(indent + 1)
        nxt = self._next()
        assert nxt is None or nxt[0] < indent, f"line {self.i + 1}: unexpected indentation"
        return out


def load_yaml(path: Path) -> dict:
    """The mapping a CI file holds."""
    return _Yaml(path.read_text(encoding="utf-8")).node(0)


@dataclass(frozen=True)
class Step:
    """One shell step of a job; ``always`` steps run after a failed one too (``if: always()``)."""

    name: str
    script: str
    always: bool = False


@dataclass(frozen=True)
class Job:
    """A CI job as its runner would execute it: the variables it sets and its shell steps."""

    kind: str
    variables: dict[str, str]
    steps: tuple[Step, ...]


def github_job(path: Path) -> Job:
    """The one job of a GitHub workflow: its ``env`` and its ``run:`` steps (``uses:`` steps
    are the runner's own actions)."""
    doc = load_yaml(path)
    # Without `shell: bash` a step runs as `bash -e`, and a failure inside a pipe passes.
    assert doc["defaults"]["run"]["shell"] == "bash", path
    (job,) = doc["jobs"].values()
    steps = []
    for raw in job["steps"]:
        if "run" not in raw:
            continue
        assert raw.get("if", "always()") == "always()", f"{path}: a condition this test does not know: {raw['if']}"
        assert "${{" not in raw["run"], f"{path}: an expression inside a run script (put it in env)"
        steps.append(Step(raw.get("name", raw["run"]), raw["run"], "if" in raw))
    return Job("github", dict(job["env"]), tuple(steps))


def gitlab_job(path: Path) -> Job:
    """The one job of a GitLab file: its ``variables`` and its ``script:`` lines (run by
    GitLab in one shell, in order, stopping at the first failure)."""
    doc = load_yaml(path)
    (job,) = [v for v in doc.values() if isinstance(v, dict) and "script" in v]
    steps = tuple(Step(line.splitlines()[0], line) for line in job["script"])
    return Job("gitlab", dict(job.get("variables", {})), steps)


def load_job(path: Path) -> Job:
    """The job of a GitHub workflow or a GitLab file."""
    return github_job(path) if ".github" in path.parts or path.name == "github-actions.yml" else gitlab_job(path)


_GITHUB_EXPR = re.compile(r"\$\{\{\s*([\w.]+)\s*\}\}")
_GITLAB_VAR = re.compile(r"\$(?:\{(\w+)\}|(\w+))")


def job_environment(job: Job, context: dict[str, str]) -> dict[str, str]:
    """The job's variables as its runner expands them: GitHub's ``${{ ctx }}`` expressions
    and GitLab's ``$VAR`` references, from ``context``; an unknown one is an error."""
    out: dict[str, str] = {}
    for key, value in job.variables.items():
        if job.kind == "github":
            out[key] = _GITHUB_EXPR.sub(lambda m: context[m.group(1)], value)
        else:
            out[key] = _GITLAB_VAR.sub(lambda m: {**context, **out}[m.group(1) or m.group(2)], value)
    return out


@dataclass
class Ran:
    """What one executed step gave."""

    step: Step
    proc: subprocess.CompletedProcess


def run_job(job: Job, steps: tuple[Step, ...], cwd: Path, env: dict[str, str]) -> list[Ran]:
    """Execute shell steps the way the job's runner does: a GitHub step in its own
    ``bash -eo pipefail``, skipped after a failure unless it is ``always``; a GitLab
    script in one such shell."""
    bash = ["bash", "--noprofile", "--norc", "-eo", "pipefail", "-c"]
    if job.kind == "gitlab":
        script = "\n".join(s.script for s in steps)
        proc = subprocess.run(
            [*bash, script], cwd=cwd, env=env, capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S
        )
        return [Ran(Step("script", script), proc)]
    ran: list[Ran] = []
    for step in steps:
        if ran and any(r.proc.returncode for r in ran) and not step.always:
            continue
        proc = subprocess.run(
            [*bash, step.script], cwd=cwd, env=env, capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S
        )
        ran.append(Ran(step, proc))
    return ran


def _failures(ran: list[Ran]) -> str:
    return "\n".join(f"--- {r.step.name}: exit {r.proc.returncode}\n{r.proc.stdout}\n{r.proc.stderr}" for r in ran)


def _from(job: Job, marker: str) -> tuple[Step, ...]:
    """The steps from the first one whose script contains ``marker`` on."""
    start = next(i for i, s in enumerate(job.steps) if marker in s.script)
    return job.steps[start:]


# --- a clean machine: no checkout on any path, only the registry and the harness repository --


def _base_env() -> dict[str, str]:
    """This process's environment less everything that points into the checkout or its
    virtual environment, or configures the harness (pip's own settings, the registry, stay)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("HARNESS_", "PYTHON", "VIRTUAL_ENV", "GITHUB_", "CI_", "PYTEST_", "GIT_"))
    }
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p and not p.startswith(str(ROOT)))
    return env


def _runner_env(kind: str, workdir: Path, venv: Path | None) -> tuple[dict[str, str], dict[str, str]]:
    """The environment a fresh runner gives a job (its Python first on PATH), and the
    context its variables are expanded from."""
    env = _base_env()
    if venv is not None:
        env["PATH"] = os.pathsep.join([str(venv / "bin"), env["PATH"]])
        env["VIRTUAL_ENV"] = str(venv)
    env["CI"] = "true"
    if kind == "github":
        summary = workdir.parent / f"{workdir.name}-summary.md"
        summary.touch()
        env.update(GITHUB_ACTIONS="true", GITHUB_WORKSPACE=str(workdir), GITHUB_STEP_SUMMARY=str(summary))
        return env, {"github.workspace": str(workdir)}
    env.update(GITLAB_CI="true", CI_PROJECT_DIR=str(workdir))
    return env, {"CI_PROJECT_DIR": str(workdir)}


def _tracked_files(root: Path, under: str = "") -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z", "--", under or "."],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    # -c also lists a tracked file deleted in the work tree: the snapshot is the work tree.
    return [f for f in out.split("\0") if f and (root / f).is_file()]


def _copy_files(src: Path, files: list[str], dest: Path, strip: str = "") -> None:
    for f in files:
        target = dest / f.removeprefix(strip)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / f, target)


def pinned_ref() -> str:
    """The one harness tag every CI example pins."""
    refs = {p.name: load_job(p).variables["HARNESS_REF"] for p in [*GATE_FILES.values(), *PLUGIN_FILES.values()]}
    assert len(set(refs.values())) == 1, f"the examples pin different harness tags: {refs}"
    return next(iter(refs.values()))


@pytest.fixture(scope="module")
def harness_repo(tmp_path_factory) -> str:
    """A git repository of the harness as this work tree has it, tagged with the pinned ref:
    what the examples clone (as a file:// URL, so that --depth is honoured)."""
    repo = tmp_path_factory.mktemp("harness-repository")
    _copy_files(ROOT, _tracked_files(ROOT), repo)
    git = ["git", "-c", "user.name=ci", "-c", "user.email=ci@example.invalid", "-c", "commit.gpgsign=false"]
    for cmd in (["init", "-q"], ["add", "-A"], ["commit", "-q", "-m", "snapshot"], ["tag", pinned_ref()]):
        subprocess.run([*git, *cmd], cwd=repo, check=True, capture_output=True, env=_base_env())
    return repo.as_uri()


@pytest.fixture(scope="module")
def lab_baseline(tmp_path_factory) -> Path:
    """A lab's committed baseline, made once by this checkout's harness: the tiny suite with
    the untrained static inverse (the reference version is the same code the gate installs)."""
    tmp = tmp_path_factory.mktemp("baseline")
    (tmp / "ci-tiny.toml").write_text(TINY_SUITE, encoding="utf-8")
    out = tmp / "run"
    env = {**_base_env(), "HARNESS_CACHE_DIR": str(tmp / "cache")}
    made = subprocess.run(
        [sys.executable, "-c", "import sys; from harness.cli import main; sys.exit(main())", "run", "suite",
         str(tmp / "ci-tiny.toml"), "--controller", GATE_VARIABLES["CONTROLLER"], "--robot", GATE_VARIABLES["ROBOT"],
         "--out", str(out), "--no-plots", "--quiet"],
        cwd=tmp, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert made.returncode == 0, made.stdout + made.stderr
    return out


def _fresh_venv(where: Path) -> Path:
    venv = where / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, env=_base_env(), timeout=600)
    return venv


def _assert_imported_from_the_job_environment(venv: Path, workdir: Path) -> None:
    where = subprocess.run(
        [str(venv / "bin" / "python"), "-c", "import harness, harness_plugins; print(harness.__file__)"],
        cwd=workdir, env=_base_env(), capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert where.startswith(str(venv)), f"harness imported from {where}, not the job's environment"


def _halve_errors(results_csv: Path) -> None:
    rows = list(csv.DictReader(results_csv.open(encoding="utf-8")))
    for row in rows:
        for key in row:
            if key.endswith("_mm") and row[key]:
                row[key] = repr(float(row[key]) / 2)
    with results_csv.open("w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


# --- fast: what the files say, and the unset repository ----------------------------------


def test_every_example_pins_this_release_of_the_harness():
    assert pinned_ref() == f"v{harness.__version__}"


def test_the_extractor_reads_the_steps_the_files_hold():
    gh = github_job(GATE_FILES["github"])
    assert [s.always for s in gh.steps] == [False, False, True]
    assert gh.steps[1].script.strip() == "bash .harness-src/examples/ci/ci-gate.sh"
    assert gh.variables["HARNESS_REPO"] == "${{ vars.HARNESS_REPO }}"
    gl = gitlab_job(GATE_FILES["gitlab"])
    assert gl.steps[-1].script == "bash .harness-src/examples/ci/ci-gate.sh"
    assert gl.variables["HARNESS_CACHE_DIR"] == "$CI_PROJECT_DIR/.harness-cache"
    assert "HARNESS_REPO" not in gl.variables  # a project CI/CD variable: the YAML must not shadow it
    # The folder the runner caches between jobs is the one the harness writes its artifacts to.
    assert load_yaml(GATE_FILES["github"])["jobs"]["gate"]["steps"][3]["with"]["path"] == ".harness-cache"
    assert gh.variables["HARNESS_CACHE_DIR"] == "${{ github.workspace }}/.harness-cache"
    assert load_yaml(GATE_FILES["gitlab"])["tracking-gate"]["cache"]["paths"] == "[.harness-cache/]"
    for path in PLUGIN_FILES.values():
        scripts = [s.script for s in load_job(path).steps]
        assert any("pip install -c .harness-src/constraints.txt -e ." in s for s in scripts), path
        assert scripts[-1].strip() == "python -m pytest -q tests --harness-baseline baselines", path


@pytest.mark.parametrize("path", [*GATE_FILES.values(), *PLUGIN_FILES.values()], ids=lambda p: p.name)
def test_an_unset_harness_repository_stops_the_job_with_one_line(path, tmp_path):
    job = load_job(path)
    env, context = _runner_env(job.kind, tmp_path, None)
    context["vars.HARNESS_REPO"] = ""  # what GitHub gives for a variable nobody set
    env.update(job_environment(job, context))
    ran = run_job(job, job.steps, tmp_path, env)
    first = ran[0].proc
    assert first.returncode == 2, _failures(ran)
    assert first.stderr.splitlines() == [first.stderr.strip()] and first.stderr.startswith(
        "error: HARNESS_REPO is not set"
    )
    assert not (tmp_path / ".harness-src").exists()
    if job.kind == "github":
        assert [r.step.always for r in ran[1:]] == [True] * (len(ran) - 1)  # the rest was skipped


def _commands(path: Path) -> list[str]:
    """A job's shell commands, one per line, without what only one CI host has: the line
    that names where its variable is set, and GitHub's job summary."""
    lines = "\n".join(s.script for s in load_job(path).steps).splitlines()
    return [ln.strip() for ln in lines if ln.strip() and "is not set: make it a" not in ln and "GITHUB_" not in ln]


@pytest.mark.parametrize("files", [GATE_FILES, PLUGIN_FILES], ids=["gate", "plugin-template"])
def test_the_github_and_gitlab_jobs_run_the_same_commands(files):
    """Each pair runs the same commands, so one end-to-end run of each kind below (a fresh
    install is minutes) covers its pair: the gate on GitHub's file, the template on GitLab's."""
    assert _commands(files["github"]) == _commands(files["gitlab"])


# --- slow: the jobs end to end in empty environments -----------------------------------------
# One host's file per kind (the pair is the same commands, tested above): four fresh installs
# would add minutes to every CI run for no other step.


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["github"])
def test_the_tracking_gate_job_installs_and_gates_outside_the_checkout(kind, harness_repo, lab_baseline, tmp_path):
    job = load_job(GATE_FILES[kind])
    lab = tmp_path / "lab"  # the lab's controller repository: its committed baseline only
    shutil.copytree(lab_baseline, lab / GATE_VARIABLES["BASELINE"])
    venv = _fresh_venv(tmp_path / "runner")
    env, context = _runner_env(kind, lab, venv)
    context["vars.HARNESS_REPO"] = harness_repo
    variables = job_environment(job, context)
    assert set(GATE_VARIABLES) <= set(variables), "the job no longer names its controller, robot and baseline"
    env.update(variables, **GATE_VARIABLES, HARNESS_REPO=harness_repo)

    ran = run_job(job, job.steps, lab, env)
    assert all(r.proc.returncode == 0 for r in ran), _failures(ran)
    _assert_imported_from_the_job_environment(venv, lab)
    assert "No case got worse." in (lab / "gate.md").read_text()
    assert ET.parse(lab / "gate.xml").getroot().get("failures") == "0"
    assert (lab / "gate-run" / "results.csv").is_file()
    if kind == "github":
        assert "No case got worse." in Path(env["GITHUB_STEP_SUMMARY"]).read_text()

    # The same job on a controller that got worse: a baseline twice as good fails it, exit 1.
    _halve_errors(lab / GATE_VARIABLES["BASELINE"] / "results.csv")
    ran = run_job(job, _from(job, "ci-gate.sh"), lab, env)
    assert ran[0].proc.returncode == 1, _failures(ran)
    assert "ERRORS INCREASED." in (lab / "gate.md").read_text()
    assert ET.parse(lab / "gate.xml").getroot().get("failures") == "1"  # one case, so no suite row
    assert all(r.proc.returncode == 0 for r in ran[1:]), _failures(ran)
    if kind == "github":  # the comparison still reaches the job page
        assert "ERRORS INCREASED." in Path(env["GITHUB_STEP_SUMMARY"]).read_text()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gitlab"])
def test_the_plugin_template_ci_installs_the_harness_then_the_plugin(kind, harness_repo, tmp_path):
    path = PLUGIN_FILES[kind]
    job = load_job(path)
    plugin = tmp_path / "plugin"  # the template, as a plugin author's new repository
    _copy_files(
        ROOT, _tracked_files(ROOT, "examples/harness-example-plugin"), plugin, "examples/harness-example-plugin/"
    )
    assert (plugin / path.relative_to(TEMPLATE)).is_file()
    venv = _fresh_venv(tmp_path / "runner")
    env, context = _runner_env(kind, plugin, venv)
    context["vars.HARNESS_REPO"] = harness_repo
    env.update(job_environment(job, context), HARNESS_REPO=harness_repo)
    env["HARNESS_CACHE_DIR"] = str(tmp_path / "runner" / "cache")  # a fresh runner's empty cache

    ran = run_job(job, job.steps, plugin, env)
    assert all(r.proc.returncode == 0 for r in ran), _failures(ran)
    _assert_imported_from_the_job_environment(venv, plugin)
    out = "".join(r.proc.stdout for r in ran)
    assert "example-point-arm: ok\nexample-proportional: ok" in out
    assert re.search(r"^6 passed in ", out, re.M), out  # nothing skipped: the baseline was compared
