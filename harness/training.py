"""Fitting a trainable controller's pipeline for a robot, through the artifact cache.

A controller is trainable when it is a ``harness.TrainableController``: it has
``fit(robot_factory, *, seed, workdir, progress)`` (which writes its artifact into
``workdir`` and returns JSON metadata) and ``load(artifact_dir)``. ``ensure`` loads a
cached artifact or runs ``fit`` once and caches it, keyed by (controller, config, robot spec, seed, versions).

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
from harness.interfaces import Controller, Robot, TrainableController
from harness.provenance import controller_versions, versions  # noqa: F401  # their names here before 0.7.0
from harness.spec import RobotSpec


def is_trainable(controller: Controller) -> bool:
    """Whether ``controller`` has a training pipeline (is a ``TrainableController``)."""
    return isinstance(controller, TrainableController)


def keyed_config(name: str, config: dict[str, Any], spec: RobotSpec) -> dict[str, Any]:
    """What an artifact is keyed on: the user's settings over the defaults the robot declares
    for the controller (``RobotSpec.training_defaults``), so that a robot whose defaults
    change does not reuse what was trained with the old ones. Run-time settings (declared
    ``setting(..., trained=False)``) are left out: the artifact does not depend on them."""
    merged = {**spec.training_defaults.get(name, {}), **config}
    run_time = _run_time_settings(name)
    return {k: v for k, v in merged.items() if k not in run_time}


def _run_time_settings(name: str) -> frozenset[str]:
    """The run-time settings of controller ``name``'s settings class (none without one)."""
    from harness import plugins
    from harness.settings import Settings

    schema = plugins.get_controller(name).load_settings()
    if isinstance(schema, type) and issubclass(schema, Settings):
        return schema.run_time_settings()
    return frozenset()


def artifact_key(name: str, config: dict[str, Any], spec: RobotSpec, seed: int) -> str:
    """The cache key ``ensure`` uses for controller ``name`` with the user's settings
    ``config`` on a robot with ``spec`` and training seed ``seed``; nothing is trained."""
    return cache_key(
        "controller", name, keyed_config(name, config, spec), spec.to_dict(), seed, controller_versions(name)
    )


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
    confirm: Callable[[str], bool] | None = None,
    force: bool = False,
    cache: Cache | None = None,
    log: Callable[[str], None] = print,
    progress: bool = True,
) -> Path | None:
    """Load ``controller``'s artifact from the cache, training it first if needed.

    Returns the artifact folder, or None for a controller with nothing to train.
    ``allow_train=False`` (``--no-train``) refuses to train; on hardware, training also
    needs ``allow_hardware`` (``--train`` on the command line) and ``confirm(robot_name)``
    to say yes (the command line asks the user to type the robot's name). ``force``
    retrains even when an entry exists. Building holds the entry's lock, so a second
    process asking for the same artifact waits and loads it.
    """
    if not is_trainable(controller):
        return None
    cache = cache or Cache()
    key = artifact_key(name, config, spec, seed)
    config = keyed_config(name, config, spec)  # what meta.json records, and the key reproduces
    hit = None if force else cache.get(key)
    if hit is None:
        _may_train(name, spec, allow_train, allow_hardware, confirm)
        with cache.lock(key, on_wait=log):
            hit = None if force else cache.get(key)  # built by the process we waited for
            if hit is None:
                hit = _build(controller, name, config, spec, robot_factory, seed, key, cache, log, progress)
    controller.load(hit)
    return hit


def _may_train(
    name: str, spec: RobotSpec, allow_train: bool, allow_hardware: bool, confirm: Callable[[str], bool] | None
) -> None:
    """Refuse training that was not asked for: ``--no-train``, or a real arm without
    ``--train`` and a confirmation."""
    if not allow_train:
        raise UserError(f"no trained {name} artifact for {spec.name} in the cache and --no-train was given")
    if not spec.hardware:
        return
    if not allow_hardware:
        raise UserError(
            f"no trained {name} artifact for {spec.name} in the cache; training runs on the real arm, "
            "so ask for it explicitly with --train"
        )
    if confirm is None or not confirm(spec.name):
        raise UserError(f"training {name} on {spec.name} was not confirmed (pass --yes to confirm in a script)")


def _build(
    controller: TrainableController,
    name: str,
    config: dict[str, Any],
    spec: RobotSpec,
    robot_factory: Callable[[], Robot],
    seed: int,
    key: str,
    cache: Cache,
    log: Callable[[str], None],
    progress: bool,
) -> Path:
    """Run the controller's pipeline in the entry's work folder and commit it."""
    work = cache.workdir(key)
    resumed = any(work.iterdir())
    verb = "resuming" if resumed else "training"
    log(f"{verb} {name} for {spec.name} (seed {seed}); the artifact goes to {cache.path(key)}")
    meta = controller.fit(robot_factory, seed=seed, workdir=work, progress=progress)
    base = {
        "kind": "controller",
        "name": name,
        "config": config,
        "robot_spec": spec.to_dict(),
        "seed": seed,
        "versions": controller_versions(name),
    }
    _plot_curve(work, base, log)
    return cache.commit(key, work, {**(meta or {}), **base})


def _plot_curve(work: Path, meta: dict[str, Any], log: Callable[[str], None]) -> None:
    """The learning curve's figure, drawn into the artifact before it is committed (a
    committed entry is never written to again: its hashes cover every file), titled by
    what was trained (``meta``: controller, robot, seed, settings), not by the cache key."""
    from harness import plots

    curve = work / "learning_curve.csv"
    if not curve.is_file():
        return
    try:
        plots.plot_learning_curve(curve, work / plots.LEARNING_CURVE_PNG, title=plots.learning_curve_title(meta))
    except Exception as exc:  # a figure is never worth a training
        log(f"no {plots.LEARNING_CURVE_PNG}: {type(exc).__name__}: {exc}")
