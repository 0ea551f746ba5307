"""``harness doctor``: whether this installation is sound and, for each thing that is not,
the one command that fixes it.

The distribution is ``soft-robot-harness``; its import name and its command are
``harness``, and so are the name of an unrelated project on the package index and the
name this project had before. A plugin that still requires ``harness`` pulls that project
in, which installs a ``harness`` command of its own (and may ship files under
``harness/``); ``pip uninstall harness`` then deletes the command, and any file both
installed, so the fix is to uninstall it and *then* force-reinstall this distribution from
wherever it came from (its ``direct_url.json``, PEP 610: an editable checkout, a folder, a
VCS URL, a wheel, or the index).

Nothing here imports torch; the plugins' entry points are imported, as ``harness plugins``
imports them, each failure caught. ``python -m harness.doctor`` runs the same checks when
the ``harness`` command itself is gone.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import sys
import sysconfig
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

SELF_DIST = "soft-robot-harness"
IMPOSTOR = "harness"
ENTRY_POINT = "harness.cli:main"
CPU_INDEX = "https://download.pytorch.org/whl/cpu"

OK, PROBLEM, OPTIONAL, NOTE = "ok", "problem", "optional", "note"

# What each extra of pyproject.toml turns on; its packages are read from the installed metadata.
EXTRA_USES = {
    "hardware": "motion capture (Vicon, OptiTrack, Qualisys, VRPN) for the real arms",
    "ray": "harness sweep --executor ray",
    "bench": "the stable-baselines3 / sb3-contrib baselines (benchmarks/) and their tests",
    "live": "harness run --live: the running case streamed to Foxglove",
    "cosserat": "the robots i-support-cr and am-i-support-cr: both arms as Cosserat rods (PyElastica)",
    "test": "the test suite (pytest) and the linter (ruff)",
}


@dataclass(frozen=True)
class Finding:
    """One check's outcome: ``status`` is ok, problem (exit 1), optional (an extra that is
    not installed) or note (worth knowing, not wrong); ``fix`` is one shell command line."""

    check: str
    status: str
    message: str
    fix: str = ""


def canonical(name: str) -> str:
    """A distribution name as the package index compares them (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _pip() -> list[str]:
    """How to call the pip of this very environment: ``python -m pip`` when ``python`` on
    PATH is this interpreter, its full path otherwise (a bare ``pip`` may be another one)."""
    on_path = shutil.which("python")
    same = on_path is not None and os.path.abspath(on_path) == os.path.abspath(sys.executable)
    return ["python" if same else sys.executable, "-m", "pip"]


def _shell(*commands: list[str]) -> str:
    return " && ".join(shlex.join(c) for c in commands)


@dataclass(frozen=True)
class Source:
    """Where an installed distribution came from, as its ``direct_url.json`` records it."""

    name: str
    version: str
    kind: str
    """editable, directory, vcs, archive, or index (no ``direct_url.json``)."""
    url: str = ""
    vcs: str = ""
    revision: str = ""

    @property
    def checkout(self) -> Path | None:
        """The local folder it was installed from (editable or directory), if any."""
        if self.kind not in ("editable", "directory") or urlparse(self.url).scheme != "file":
            return None
        return Path(unquote(urlparse(self.url).path))

    def describe(self) -> str:
        """Where it came from, in words."""
        if self.kind == "editable":
            return f"editable from {self.checkout}"
        if self.kind == "directory":
            return f"from the folder {self.checkout}"
        if self.kind == "vcs":
            return f"from {self.vcs}+{self.url}" + (f"@{self.revision}" if self.revision else "")
        if self.kind == "archive":
            return f"from {self.url}"
        return "from the package index"

    def requirement(self, extras: Sequence[str] = ()) -> list[str]:
        """The pip arguments naming this source again, with ``extras``."""
        tail = f"[{','.join(extras)}]" if extras else ""
        folder = self.checkout
        if folder is not None:
            # The checkout's constraints pin the CPU build of torch, should pip resolve it again.
            pins = ["-c", str(folder / "constraints.txt")] if (folder / "constraints.txt").is_file() else []
            return [*pins, *(["-e"] if self.kind == "editable" else []), f"{folder}{tail}"]
        if self.kind == "vcs":
            at = f"@{self.revision}" if self.revision else ""
            return [f"{self.name}{tail} @ {self.vcs}+{self.url}{at}"]
        if self.kind == "archive":
            local = Path(unquote(urlparse(self.url).path)) if urlparse(self.url).scheme == "file" else None
            if local is not None and local.is_file():
                return [f"{local}{tail}"]
            return [f"{self.name}{tail} @ {self.url}"]
        return [f"{self.name}{tail}=={self.version}" if self.version else f"{self.name}{tail}"]

    def install(self, extras: Sequence[str] = (), reinstall: bool = False) -> list[str]:
        """The pip command installing it (with ``extras``) from the same source; ``reinstall``
        rewrites its own files and command, leaving its requirements as they are."""
        again = ["--force-reinstall", "--no-deps"] if reinstall else []
        return [*_pip(), "install", *again, *self.requirement(extras)]


def source_of(dist: metadata.Distribution) -> Source:
    """The :class:`Source` of an installed distribution."""
    name, version = dist.metadata["Name"] or "?", dist.version or ""
    try:
        data = json.loads(dist.read_text("direct_url.json") or "null")
    except ValueError:
        data = None
    if not isinstance(data, dict):
        return Source(name, version, "index")
    url = str(data.get("url", ""))
    if isinstance(data.get("dir_info"), dict):
        return Source(name, version, "editable" if data["dir_info"].get("editable") else "directory", url)
    if isinstance(data.get("vcs_info"), dict):
        vcs = data["vcs_info"]
        return Source(name, version, "vcs", url, str(vcs.get("vcs", "git")), str(vcs.get("commit_id", "")))
    if isinstance(data.get("archive_info"), dict):
        return Source(name, version, "archive", url)
    return Source(name, version, "index")


def _installed(name: str) -> list[metadata.Distribution]:
    """Every distribution called ``name`` on sys.path, the ones an installer wrote first:
    a build folder's ``*.egg-info`` beside a checkout is found too, but installs nothing."""
    seen, found = set(), []
    for d in metadata.distributions(name=name):
        key = (str(d.locate_file("")), d.version)
        if key not in seen:
            seen.add(key)
            found.append(d)
    return sorted(found, key=lambda d: d.read_text("INSTALLER") is None and d.read_text("direct_url.json") is None)


def _own() -> metadata.Distribution | None:
    found = _installed(SELF_DIST)
    return found[0] if found else None


def _own_source(own: metadata.Distribution | None) -> Source:
    """Where this harness was installed from; not installed, the checkout it is imported
    from (when it is one) or the index."""
    if own is not None:
        return source_of(own)
    root = _package_dir().parent
    if (root / "pyproject.toml").is_file():
        return Source(SELF_DIST, "", "editable", root.as_uri())
    return Source(SELF_DIST, "", "index")


def _package_dir() -> Path:
    import harness

    return Path(harness.__file__).resolve().parent


def _req_name(requirement: str) -> str:
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    return canonical(m.group(1)) if m else ""


def _is_installed(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


# --------------------------------------------------------------------------- the checks


def check_version(own: metadata.Distribution | None) -> list[Finding]:
    """The harness and contract versions, and whether the installed metadata is this code's."""
    from harness import CONTRACT_VERSION, __version__

    head = f"harness {__version__}, plugin contract {CONTRACT_VERSION}"
    if own is None:
        source = _own_source(None)
        return [
            Finding(
                "install",
                PROBLEM,
                f"{head}, imported from {_package_dir()}, but no {SELF_DIST} distribution is installed in this "
                "environment: the harness command and the built-in plugins come from its metadata",
                _shell(source.install()),
            )
        ]
    source = source_of(own)
    out = [Finding("install", OK, f"{head}; {SELF_DIST} {own.version} installed {source.describe()}")]
    if own.version != __version__:
        out.append(
            Finding(
                "metadata",
                NOTE,
                f"the installed metadata is of {own.version} and the code is {__version__}: entry points, commands "
                "and requirements added since are missing until it is installed again",
                _shell(source.install()),
            )
        )
    return out


def _owns_script(dist: metadata.Distribution) -> str | None:
    """The ``harness`` console script ``dist`` declares (its target), or None."""
    for ep in dist.entry_points:
        if ep.group == "console_scripts" and ep.name == "harness":
            return ep.value.strip()
    return None


def _old_self(dist: metadata.Distribution) -> bool:
    """Whether a distribution called ``harness`` is this project under its old name."""
    return _owns_script(dist) == ENTRY_POINT or any(ep.group == "harness" for ep in dist.entry_points)


def _impostors(own: metadata.Distribution | None) -> list[metadata.Distribution]:
    """Distributions other than ours named ``harness`` or declaring a ``harness`` command
    that is not ``harness.cli:main``."""
    out = [d for d in _installed(IMPOSTOR) if d.read_text("INSTALLER") is not None or d.files]
    own_name = canonical(own.metadata["Name"]) if own is not None else SELF_DIST
    for d in metadata.distributions():
        name = canonical(d.metadata["Name"] or "")
        if name in (own_name, IMPOSTOR) or any(canonical(o.metadata["Name"] or "") == name for o in out):
            continue
        target = _owns_script(d)
        if target is not None and target != ENTRY_POINT:
            out.append(d)
    return out


def _package_is_ours(own: metadata.Distribution | None) -> bool:
    """Whether the imported ``harness`` package is the one our distribution installed."""
    if own is None:
        return False
    pkg = _package_dir()
    folder = source_of(own).checkout
    if source_of(own).kind == "editable" and folder is not None:
        return (folder / "harness").resolve() == pkg
    for f in own.files or []:
        if str(f).replace("\\", "/") == "harness/__init__.py":
            return Path(own.locate_file(f)).resolve() == pkg / "__init__.py"
    return False


def check_impostor(own: metadata.Distribution | None) -> list[Finding]:
    """Another distribution called ``harness``, or one owning the ``harness`` command, or a
    ``harness`` package that is not ours; the fix uninstalls it, then reinstalls ours."""
    impostors = _impostors(own)
    ours = _package_is_ours(own)
    if not impostors and (ours or own is None):
        return [Finding("impostor", OK, "no other distribution installs the harness package or command")]
    said = []
    for d in impostors:
        name, version = d.metadata["Name"], d.version
        if canonical(name) == IMPOSTOR:
            what = "this project under its old name" if _old_self(d) else "the unrelated project of that name"
            said.append(f"distribution {name} {version} ({what})")
        else:
            said.append(f"distribution {name} {version}, whose harness command runs {_owns_script(d)}")
    shared = sorted({str(f) for d in impostors for f in (d.files or []) if str(f).startswith("harness/")})
    if shared and _own_source(own).kind != "editable":  # an editable install's files live in its checkout
        said.append(f"its files overlap ours ({shared[0]}, ...), so uninstalling it deletes them too")
    elif shared:
        said.append(f"its files under harness/ ({shared[0]}, ...) can shadow the checkout's")
    if not ours and own is not None:
        said.append(f"the imported harness package ({_package_dir()}) is not the one {SELF_DIST} installed")
    uninstall = [*_pip(), "uninstall", "-y", *sorted({d.metadata["Name"] for d in impostors})]
    reinstall = _own_source(own).install(reinstall=True)
    if any(_owns_script(d) is not None or any(_is_script(f) for f in d.files or []) for d in impostors):
        why = "; the uninstall also deletes the harness command, which the reinstall puts back"
    else:
        why = "; the reinstall puts back any file of ours the uninstall takes" if impostors else ""
    return [
        Finding(
            "impostor",
            PROBLEM,
            "; ".join(said) + why,
            _shell(uninstall, reinstall) if impostors else _shell(reinstall),
        )
    ]


def _is_script(f: Any) -> bool:
    """Whether a RECORD entry is a ``harness`` command."""
    p = Path(str(f))
    return p.name in ("harness", "harness.exe") and p.parent.name in ("bin", "Scripts")


def _script_path(own: metadata.Distribution | None) -> Path:
    """Where our ``harness`` command is (its RECORD says), or would be (this environment's scripts)."""
    for f in (own.files or []) if own is not None else []:
        if _is_script(f):
            return Path(own.locate_file(f)).resolve()  # type: ignore[union-attr]
    return Path(sysconfig.get_path("scripts")) / ("harness.exe" if os.name == "nt" else "harness")


def check_command(own: metadata.Distribution | None, script: Path | None = None) -> list[Finding]:
    """The ``harness`` command exists and runs ``harness.cli:main``; the one on PATH is it."""
    script = script if script is not None else _script_path(own)
    reinstall = _shell(_own_source(own).install(reinstall=True))
    if not script.is_file():
        return [
            Finding(
                "command",
                PROBLEM,
                f"the harness command is missing ({script} does not exist; 'pip uninstall harness' deletes it, "
                "since both distributions install one)",
                reinstall,
            )
        ]
    text = script.read_bytes()[:4096].decode("utf-8", "replace")
    if os.name != "nt" and not re.search(r"^from harness\.cli import main\b", text, re.M):
        names = sorted({d.metadata["Name"] for d in _impostors(own)})
        fix = (
            _shell([*_pip(), "uninstall", "-y", *names], _own_source(own).install(reinstall=True))
            if names
            else reinstall
        )
        return [
            Finding("command", PROBLEM, f"{script} is not this harness's command (it does not run {ENTRY_POINT})", fix)
        ]
    out = [Finding("command", OK, f"{script} runs {ENTRY_POINT}")]
    found = shutil.which("harness")
    if found is None:
        out.append(Finding("path", NOTE, f"no harness on PATH: activate this environment, or call {script}"))
    elif os.path.abspath(found) != os.path.abspath(script):
        out.append(Finding("path", NOTE, f"harness on PATH is {found}, not {script}: activate this environment"))
    return out


def check_requirers(own: metadata.Distribution | None) -> list[Finding]:
    """Installed distributions requiring ``harness``: installing or upgrading them pulls the
    unrelated project back."""
    out, seen = [], set()
    for d in metadata.distributions():
        name = d.metadata["Name"] or "?"
        if canonical(name) in (IMPOSTOR, SELF_DIST) or canonical(name) in seen:
            continue
        seen.add(canonical(name))
        if any(_req_name(r) == IMPOSTOR for r in d.requires or []):
            out.append(
                Finding(
                    "requirement",
                    PROBLEM,
                    f"distribution {name} {d.version} requires 'harness', the unrelated project, so installing or "
                    f"upgrading it pulls that back: its requirement must be '{SELF_DIST}' (in its pyproject.toml); "
                    "until it is, install it without its requirements",
                    _shell(source_of(d).install(reinstall=True)),
                )
            )
    return out or [Finding("requirement", OK, f"no installed distribution requires 'harness' instead of {SELF_DIST}")]


def check_dependencies(own: metadata.Distribution | None) -> list[Finding]:
    """Every requirement of ours (the extras aside) is installed."""
    if own is None:
        return []
    needed = [r for r in own.requires or [] if ";" not in r]
    missing = [_req_name(r) for r in needed if _is_installed(_req_name(r)) is None]
    if missing:
        return [
            Finding(
                "dependencies",
                PROBLEM,
                f"required but not installed: {', '.join(missing)}",
                _shell(source_of(own).install()),
            )
        ]
    return [Finding("dependencies", OK, f"all {len(needed)} requirements installed")]


def _env_list(var: str) -> set[str]:
    return {x.strip() for x in os.environ.get(var, "").split(",") if x.strip()}


def check_plugins() -> list[Finding]:
    """Every entry point of group ``harness`` imports; then the registry builds (hooks,
    records, contract versions, no name twice)."""
    from harness import plugins

    out, loaded = [], []
    disabled = _env_list("HARNESS_DISABLED_PLUGINS")
    only_self = os.environ.get("HARNESS_DISABLE_PLUGIN_AUTOLOAD", "") not in ("", "0")
    for ep in metadata.entry_points(group=plugins.GROUP):
        dist = ep.dist.metadata["Name"] if ep.dist is not None else "?"
        if ep.name in disabled or (only_self and canonical(dist) != SELF_DIST):
            why = "HARNESS_DISABLED_PLUGINS" if ep.name in disabled else "HARNESS_DISABLE_PLUGIN_AUTOLOAD"
            out.append(Finding("plugin", NOTE, f"plugin {ep.name!r} (distribution {dist}) is skipped by {why}"))
            continue
        try:
            ep.load()
        except (Exception, SystemExit) as exc:
            module = ep.value.partition(":")[0].strip()
            missing = getattr(exc, "name", None) if isinstance(exc, ModuleNotFoundError) else None
            # A missing requirement comes back with an install that resolves requirements;
            # the plugin's own files with a reinstall of them.
            needs_deps = bool(missing) and not f"{module}.".startswith(f"{missing}.")
            if ep.dist is not None:
                fix = _shell(source_of(ep.dist).install(reinstall=not needs_deps))
            else:
                fix = ""
            out.append(
                Finding(
                    "plugin",
                    PROBLEM,
                    f"plugin {ep.name!r} (distribution {dist} {ep.dist.version if ep.dist else ''}) failed to load: "
                    f"{plugins.one_line(exc)} (python -c 'import {module}' shows where); fix or reinstall it, or "
                    f"skip it with HARNESS_DISABLED_PLUGINS={ep.name}",
                    fix,
                )
            )
            continue
        loaded.append(ep.name)
    if loaded:
        out.insert(0, Finding("plugins", OK, f"{len(loaded)} entry points load ({', '.join(loaded)})"))
    try:
        reg = plugins.build_registry()
    except Exception as exc:  # a diagnosis goes on whatever a plugin does
        out.append(
            Finding(
                "registry", PROBLEM, plugins.one_line(exc) if not isinstance(exc, plugins.PluginError) else str(exc)
            )
        )
    else:
        counts = ", ".join(f"{len(reg.records(k))} {k}s" for k in plugins.KINDS).replace("trajectorys", "trajectories")
        out.append(Finding("registry", OK, counts))
    return out


def extras_of(own: metadata.Distribution | None) -> dict[str, list[str]]:
    """Each extra of our distribution and the distributions it adds (from its metadata)."""
    extras: dict[str, list[str]] = {}
    for r in (own.requires or []) if own is not None else []:
        m = re.search(r"""extra\s*==\s*["']([^"']+)["']""", r)
        if m:
            extras.setdefault(m.group(1), []).append(_req_name(r))
    return dict(sorted(extras.items()))


def check_extras(own: metadata.Distribution | None) -> list[Finding]:
    """Which optional extras are installed, what each enables, how to add a missing one."""
    out = []
    for extra, names in extras_of(own).items():
        uses = EXTRA_USES.get(extra, "")
        have = {n: _is_installed(n) for n in names}
        missing = [n for n, v in have.items() if v is None]
        if not missing:
            listed = ", ".join(f"{n} {v}" for n, v in have.items())
            out.append(Finding(f"extra {extra}", OK, f"installed ({listed})" + (f": {uses}" if uses else "")))
            continue
        out.append(
            Finding(
                f"extra {extra}",
                OPTIONAL,
                f"not installed ({', '.join(missing)} missing)" + (f"; it enables {uses}" if uses else ""),
                _shell(_own_source(own).install(extras=[extra])),
            )
        )
    return out


def _cuda_of(torch: metadata.Distribution) -> str | None:
    """The CUDA version torch was built for, read from ``torch/version.py`` (no import)."""
    try:
        text = Path(torch.locate_file("torch/version.py")).read_text()
    except OSError:
        return None
    m = re.search(r"""^cuda\s*(?::[^=]*)?=\s*['"]([^'"]+)['"]""", text, re.M)
    return m.group(1) if m else None


def has_gpu() -> bool:
    """Whether this machine shows an NVIDIA GPU (its driver's files), without importing torch."""
    return Path("/proc/driver/nvidia/version").exists() or any(Path("/dev").glob("nvidia[0-9]*"))


def check_torch(gpu: Callable[[], bool] = has_gpu) -> list[Finding]:
    """A CUDA build of torch where no GPU is: several GB that never run (informational)."""
    found = _installed("torch")
    if not found:
        return []  # a missing requirement: the dependencies check says so
    torch = found[0]
    cuda = _cuda_of(torch)
    if cuda is None:
        return [Finding("torch", OK, f"torch {torch.version} (CPU build)")]
    if gpu():
        return [Finding("torch", OK, f"torch {torch.version} (CUDA {cuda} build; this machine has an NVIDIA GPU)")]
    base = torch.version.split("+")[0]
    cpu = [*_pip(), "install", "--force-reinstall", "--no-deps", f"torch=={base}", "--index-url", CPU_INDEX]
    nvidia = sorted(
        n
        for n in (_req_name(r) for r in torch.requires or [] if "extra" not in r)
        if n.startswith("nvidia-") and _is_installed(n) is not None
    )
    fix = _shell(cpu, [*_pip(), "uninstall", "-y", *nvidia]) if nvidia else _shell(cpu)
    return [
        Finding(
            "torch",
            NOTE,
            f"torch {torch.version} is a CUDA {cuda} build and this machine shows no NVIDIA GPU: the CPU build "
            "(what constraints.txt is for) is several GB smaller and as fast here",
            fix,
        )
    ]


def check_cache() -> list[Finding]:
    """The artifact cache: where it is, whether it can be written, whether it holds foreign files."""
    from harness.artifacts import Cache, cache_root

    root = cache_root()
    existing = next((q for q in (root, *root.parents) if q.exists()), None)
    if existing is None or not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        return [
            Finding(
                "cache",
                PROBLEM,
                f"the cache {root} cannot be written ({existing} is not a writable folder): training cannot keep "
                "what it trained",
                "export HARNESS_CACHE_DIR=" + shlex.quote(str(Path.home() / ".cache" / "harness")),
            )
        ]
    foreign = Cache(root).foreign()
    state = "exists" if root.is_dir() else "is created on first training"
    out = [Finding("cache", OK, f"{root} ({state}, writable)")]
    if foreign:
        out.append(
            Finding(
                "cache",
                NOTE,
                f"{root} holds {len(foreign)} item(s) that are no cache entries ({foreign[0]!r}, ...): "
                "'harness cache clear' refuses to empty it; point HARNESS_CACHE_DIR at a folder of its own",
            )
        )
    return out


def findings() -> list[Finding]:
    """Every check, in the order a reader fixes them."""
    own = _own()
    out: list[Finding] = []
    for check in (check_version, check_impostor, check_command, check_requirers, check_dependencies):
        out += check(own)
    out += check_plugins()
    out += check_extras(own)
    out += check_torch()
    out += check_cache()
    return out


def render(found: list[Finding]) -> str:
    """The report: one line per finding, its fix below it."""
    lines = []
    for f in found:
        lines.append(f"{f.status:<8}  {f.check}: {f.message}")
        if f.fix:
            lines.append(f"{'':<8}  {'install' if f.status == OPTIONAL else 'fix'}: {f.fix}")
    problems = sum(f.status == PROBLEM for f in found)
    lines.append(f"{problems} problem(s)" if problems else "no problems")
    return "\n".join(lines)


def run(as_json: bool = False) -> int:
    """Print the report (or JSON); exit status 1 when there is a problem, else 0."""
    found = findings()
    if as_json:
        print(json.dumps([asdict(f) for f in found], indent=2))
    else:
        print(render(found))
    return 1 if any(f.status == PROBLEM for f in found) else 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable: a list of {check, status, message, fix}")


def _cmd_doctor(args: argparse.Namespace) -> int:
    return run(args.json)


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``doctor`` to the ``harness`` subcommands; return its handler."""
    dr = sub.add_parser(
        "doctor",
        help="check the installation (an impostor 'harness', broken plugins, extras, torch build, cache) "
        "and print the command that fixes each problem",
    )
    _add_arguments(dr)
    return {"doctor": _cmd_doctor}


def main(argv: list[str] | None = None) -> int:
    """``python -m harness.doctor``: the same report when the ``harness`` command is gone."""
    p = argparse.ArgumentParser(prog="python -m harness.doctor", description=__doc__.splitlines()[0])
    _add_arguments(p)
    return run(p.parse_args(argv).json)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
