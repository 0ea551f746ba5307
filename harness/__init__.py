"""harness: a plugin-based benchmarking harness for soft-robot controllers.

The public API that plugins import. Nothing here imports torch.
"""

from harness.errors import PluginError, UserError
from harness.hookspecs import (
    CONTRACT_VERSION,
    ControllerRecord,
    ExecutorRecord,
    MetricRecord,
    ModelRecord,
    RobotRecord,
    ScenarioFamilyRecord,
    SuiteRecord,
    TrajectoryRecord,
    hookimpl,
)
from harness.interfaces import (
    ROBOT_CAPABILITIES,
    Controller,
    Model,
    PluginDeprecationWarning,
    RealTime,
    Robot,
    RobotView,
    Rollout,
    SamplesReachable,
    StaticInverse,
    SteadyState,
    TrainableController,
)
from harness.settings import SettingError, Settings, derived_seed, setting
from harness.spec import MAX_CASE_SECONDS, MAX_SEED, MM_PER_M, NOMINAL, SCENARIO_FAMILIES, RobotSpec, Scenario

__version__ = "0.8.0"
"""The package's version (CHANGELOG.md); ``CONTRACT_VERSION`` is the plugin contract's."""

# Public modules, imported on first use so that ``import harness`` stays light.
_PUBLIC_MODULES = (
    "artifacts",
    "calibration",
    "compare",
    "datasets",
    "metrics",
    "modeling",
    "plugins",
    "progress",
    "recording",
    "results",
    "runner",
    "settings",
    "suite",
    "sweep",
    "testing",
    "training",
    "trajectories",
)


def __getattr__(name: str):  # PEP 562
    if name in _PUBLIC_MODULES:
        import importlib

        return importlib.import_module(f"harness.{name}")
    raise AttributeError(f"module 'harness' has no attribute {name!r}")


__all__ = [
    "CONTRACT_VERSION",
    "MAX_CASE_SECONDS",
    "MAX_SEED",
    "MM_PER_M",
    "NOMINAL",
    "SCENARIO_FAMILIES",
    "Controller",
    "ControllerRecord",
    "ExecutorRecord",
    "MetricRecord",
    "Model",
    "ModelRecord",
    "PluginDeprecationWarning",
    "PluginError",
    "ROBOT_CAPABILITIES",
    "Robot",
    "RobotRecord",
    "RealTime",
    "RobotView",
    "Rollout",
    "SamplesReachable",
    "RobotSpec",
    "Scenario",
    "ScenarioFamilyRecord",
    "SettingError",
    "Settings",
    "StaticInverse",
    "SteadyState",
    "SuiteRecord",
    "TrainableController",
    "TrajectoryRecord",
    "UserError",
    "__version__",
    "derived_seed",
    "hookimpl",
    "setting",
]
