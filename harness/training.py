"""Fitting a trainable controller's pipeline for a robot, through the artifact cache.

A controller is trainable when it has ``fit(robot_factory, config, *, seed, workdir,
progress)``
(which writes its artifact into ``workdir`` and returns JSON metadata) and
``load(artifact_dir)``. ``ensure`` loads a cached artifact or runs ``fit`` once and
caches it, keyed by (controller, config, robot spec, seed, versions).

``workdir`` survives an interruption (it lives in the cache under ``.work/``), so a
pipeline that skips the steps whose outputs are already there resumes where it
stopped; once ``fit`` returns, the folder is committed as the cache entry in one rename.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from harness.artifacts import Cache, cache_key
from harness.errors import UserError
from harness.interfaces import Controller, Robot
from harness.spec import RobotSpec


def is_trainable(controller: Controller) -> bool:
    """Whether ``controller`` declares a training pipeline."""
    return callable(getattr(controller, "fit", None)) and callable(getattr(controller, "load", None))


def versions() -> dict[str, str]:
    """Versions that change what a training run produces."""
    import platform

    from harness import __version__

    out = {"harness": __version__, "python": platform.python_version()}
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


def artifact_key(name: str, config: dict[str, Any], spec: RobotSpec, seed: int) -> str:
    """The cache key ``ensure`` uses for controller ``name`` with the user's settings
    ``config`` on a robot with ``spec`` and training seed ``seed``; nothing is trained."""
    return cache_key("controller", name, config, spec.to_dict(), seed, versions())


def ensure(
    controller: Controller,
    name: str,
    config: dict[str, Any],
    spec: RobotSpec,
    robot_factory: Callable[[], Robot],
    *,
    seed: int = 0,
    allow_train: bool = True,
    allow_hardware: bool = False,
    cache: Cache | None = None,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> Path | None:
    """Load ``controller``'s artifact from the cache, training it first if needed.

    Returns the artifact folder, or None for a controller with nothing to train.
    ``allow_train=False`` (``--no-train``) refuses to train; on hardware, training also
    needs ``allow_hardware`` (``--train`` on the command line).
    """
    if not is_trainable(controller):
        return None
    cache = cache or Cache()
    key = artifact_key(name, config, spec, seed)
    hit = cache.get(key)
    if hit is None:
        if spec.hardware and not allow_hardware:
            raise UserError(
                f"no trained {name} artifact for {spec.name} in the cache; training runs on the real arm, "
                "so ask for it explicitly with --train"
            )
        if not allow_train:
            raise UserError(f"no trained {name} artifact for {spec.name} in the cache and --no-train was given")
        work = cache.workdir(key)
        resumed = any(work.iterdir())
        log(
            f"{'resuming' if resumed else 'training'} {name} for {spec.name} (seed {seed}); "
            f"the artifact goes to {cache.path(key)}"
        )
        meta = controller.fit(  # type: ignore[attr-defined]
            robot_factory, config, seed=seed, workdir=work, progress=progress
        )
        hit = cache.commit(
            key,
            work,
            {
                "kind": "controller",
                "name": name,
                "config": config,
                "robot_spec": spec.to_dict(),
                "seed": seed,
                "versions": versions(),
                **(meta or {}),
            },
        )
    controller.load(hit)  # type: ignore[attr-defined]
    return hit
