"""Typed settings of the shipped robots (``--robot-set key=value``), one dataclass each.

This module imports nothing heavy (no torch), so ``harness plugins show NAME`` lists the
settings without building a robot. Bounds keep a user from asking for absurd work;
inside them, a combination under which the integrator would diverge is refused when the
robot is built (a stress test, see ``PCCTwin.check_stable`` and docs/robots.md).

Units: seconds, millimetres (``_mm``), millibar (``_mbar``), newtons (``_n``), device
units for actuations (I-Support: box digits; AM-I-Support: percent of 4 bar).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from harness import Settings, setting

# The thesis's arms run at 10 Hz (Alg. 2): a command's transport delay must land inside
# the period it was sent in (the pneumatics solve one command switch per period).
_PERIOD_S = 0.1


@dataclass(frozen=True)
class TwinSettings(Settings):
    """What every physical twin accepts."""

    noise_mm: float = setting(
        0.15, "motion-capture noise, standard deviation per axis (mm); a VICON is 0.1-0.2", ge=0, le=10
    )
    substeps: int = setting(5, "integrator substeps per 100 ms control period", ge=2, le=100)
    pressure_tau: float = setting(0.2, "time constant of the chamber pressure's first-order lag (s)", ge=0.05, le=5)
    delay_s: float = setting(
        0.05, "transport delay between a command and the chamber (s), inside one period", ge=0, lt=_PERIOD_S
    )
    actuation_high: float = setting(100.0, "upper actuation bound (device units) written into the spec", gt=0, le=255)
    gravity: float = setting(9.81, "gravitational acceleration along -z (m/s^2); 0 for a bench check", ge=0, le=20)
    leak_ramp_s: float = setting(
        23.0,
        "seconds over which a chamber-leak-<i>-<pct> scenario's loss grows from 0 to pct (default: one standard case, "
        "3 s lead-in + 2 laps of 100 points at 10 Hz)",
        gt=0,
        le=3600,
    )


@dataclass(frozen=True)
class ISupportSettings(TwinSettings):
    """The I-Support twin (thesis §2.1): box digits, 0-255 on the box, 0-100 in the datasets."""

    actuation_high: float = setting(
        100.0,
        "upper actuation bound in box digits (the datasets use 100; the box allows 255; §6.5.5 used 150)",
        gt=0,
        le=255,
    )


def _am_actuation_high() -> Any:
    return setting(100.0, "upper actuation bound in percent of 4 bar", gt=0, le=100)


def _am_distal_gain() -> Any:
    return setting(0.96, "force of the distal module relative to the proximal (Fig. 2.5)", ge=0.5, le=1.5)


def _am_area(follows: str) -> Any:
    return setting(4.4e-5, f"effective chamber area (m^2); {follows} from it through Fig. 2.4", ge=1e-5, le=1e-4)


@dataclass(frozen=True)
class AMISupportSettings(TwinSettings):
    """The AM-I-Support twin (thesis §2.2): percent of 4 bar."""

    actuation_high: float = _am_actuation_high()
    distal_gain: float = _am_distal_gain()
    area: float = _am_area("the stiffnesses follow")
    c_bend: float = setting(40.0, "bending damping per module (N s/m)", ge=0, le=500)
    c_axial: float = setting(20.0, "axial damping per module (N s/m)", ge=0, le=500)


@dataclass(frozen=True)
class RealisticEffects(Settings):
    """The effects of the realistic twins (``-r1``), each with its own equation in docs/robots.md.

    Every effect is off at 0. Process noise (regulators, drift, delay jitter) and sensor
    noise (tracker, sampling jitter) come from two generators seeded by ``reset``. The
    defaults are the calibration of docs/robots.md ("Calibration of the realistic twins").
    """

    pressure_tau: float = setting(
        0.05, "time constant of the chamber pressure's first-order lag (s), after the delay", ge=0.05, le=5
    )
    delay_s: float = setting(
        0.075, "mean transport delay from a command to the chamber (s); may exceed a period", ge=0, le=0.3
    )
    delay_jitter_s: float = setting(
        0.0, "the transport delay varies per step and chamber, uniform in delay_s +- this (s)", ge=0, le=0.05
    )
    quantum: float = setting(1.0, "command resolution (device units): commands are rounded to it; 0 = off", ge=0, le=10)
    regulator_band_mbar: float = setting(
        3.0, "regulator hysteresis: half-width of the play operator on the pressure (mbar)", ge=0, le=100
    )
    regulator_noise_mbar: float = setting(
        3.0, "regulator repeatability: white noise on each chamber's pressure, per step (mbar)", ge=0, le=100
    )
    drift_mbar: float = setting(
        3.0, "slow regulator drift: stationary standard deviation of an Ornstein-Uhlenbeck offset (mbar)", ge=0, le=100
    )
    drift_tau_s: float = setting(60.0, "correlation time of the drift (s); it starts from 0 at reset", ge=1, le=3600)
    friction_n: float = setting(0.01, "braid friction: the Dahl model's sliding force per chamber (N)", ge=0, le=5)
    friction_mm: float = setting(
        0.5, "braid friction: pre-sliding length (mm), the travel over which the force builds up", ge=0.01, le=20
    )
    creep_ratio: float = setting(
        0.08, "creep: stiffness of the standard-linear-solid's Maxwell arm relative to the body's", ge=0, le=5
    )
    creep_tau_s: float = setting(8.0, "creep: relaxation time of the Maxwell arm (s)", ge=0.1, le=600)
    tracker_noise_mm_per_m_s: float = setting(
        3.0, "tracker noise growing with the point's speed (mm per m/s), on top of noise_mm", ge=0, le=50
    )
    sampling_jitter_s: float = setting(
        0.005, "the tracker reads the arm up to this long before the control tick, uniform (s)", ge=0, le=0.05
    )


@dataclass(frozen=True)
class ISupportR1Settings(RealisticEffects, ISupportSettings):
    """The realistic I-Support twin: the I-Support's settings plus the effects, and the
    damping of its module."""

    c_bend: float = setting(3.8, "bending damping of the module (N s/m)", ge=0, le=500)
    c_axial: float = setting(1.6, "axial damping of the module (N s/m)", ge=0, le=500)


@dataclass(frozen=True)
class AMISupportR1Settings(RealisticEffects, AMISupportSettings):
    """The realistic AM-I-Support twin: the AM-I-Support's settings plus the effects, the
    regulator effects scaled to its 4 bar regulators and the friction to its 20x larger
    chamber forces, and the chamber area that keeps the task space with the mass spread
    along the modules."""

    quantum: float = setting(
        100.0 / 255.0,
        "command resolution (percent of 4 bar; an 8-bit DAC): commands are rounded to it; 0 = off",
        ge=0,
        le=10,
    )
    regulator_band_mbar: float = setting(
        8.0, "regulator hysteresis: half-width of the play operator on the pressure (mbar)", ge=0, le=100
    )
    regulator_noise_mbar: float = setting(
        8.0, "regulator repeatability: white noise on each chamber's pressure, per step (mbar)", ge=0, le=100
    )
    drift_mbar: float = setting(
        8.0, "slow regulator drift: stationary standard deviation of an Ornstein-Uhlenbeck offset (mbar)", ge=0, le=100
    )
    friction_n: float = setting(0.2, "braid friction: the Dahl model's sliding force per chamber (N)", ge=0, le=5)
    tracker_noise_mm_per_m_s: float = setting(
        0.5,
        "tracker noise growing with the point's speed (mm per m/s), on top of noise_mm (calibrated per arm: "
        "the AM-I-Support moves several times faster)",
        ge=0,
        le=50,
    )
    area: float = setting(
        3.8e-5,
        "effective chamber area (m^2); with the mass spread along the modules, 3.8e-5 reaches the clean twin's "
        "task space (Fig. 6.11)",
        ge=1e-5,
        le=1e-4,
    )


@dataclass(frozen=True)
class CosseratISupportSettings(Settings):
    """The Cosserat-rod I-Support (``i-support-cr``, PyElastica): the rod's discretisation,
    its damping and the pneumatics with a flow limit and their own fill and exhaust rates."""

    noise_mm: float = setting(
        0.15, "motion-capture noise, standard deviation per axis (mm); a VICON is 0.1-0.2", ge=0, le=10
    )
    elements: int = setting(20, "elements of the rod", ge=6, le=100)
    dt_ms: float = setting(
        0.2,
        "the integrator's step (ms), a divisor of the 100 ms period; the default is the largest whose tip stays "
        "within 0.1 mm of a 10x finer step's (docs/robots.md)",
        ge=0.01,
        le=5,
    )
    damping: float = setting(6.0, "damping of the rod's velocities and spins (1/s)", ge=0, le=200)
    shear_ratio: float = setting(
        10.0, "shear modulus over Young's modulus (the rings keep the chambers parallel)", ge=0.3, le=100
    )
    pressure_tau: float = setting(0.2, "time constant of a filling chamber's pressure (s)", ge=0.02, le=5)
    exhaust_tau: float = setting(0.3, "time constant of an exhausting chamber's pressure (s)", ge=0.02, le=5)
    flow_limit_bar_s: float = setting(
        2.0, "the valves' flow limit: the fastest a chamber's pressure changes (bar/s); 0 = none", ge=0, le=100
    )
    delay_s: float = setting(
        0.05, "transport delay between a command and the chamber (s), inside one period", ge=0, lt=_PERIOD_S
    )
    actuation_high: float = setting(
        100.0, "upper actuation bound in box digits (the datasets use 100; the box allows 255)", gt=0, le=255
    )
    gravity: float = setting(9.81, "gravitational acceleration along -z (m/s^2); 0 for a bench check", ge=0, le=20)
    leak_ramp_s: float = setting(
        23.0, "seconds over which a chamber-leak-<i>-<pct> scenario's loss grows from 0 to pct", gt=0, le=3600
    )


@dataclass(frozen=True)
class CosseratAMISupportSettings(CosseratISupportSettings):
    """The Cosserat-rod AM-I-Support (``am-i-support-cr``): as the I-Support's, actuation in
    % of 4 bar, and the AM twin's chamber area and distal module."""

    elements: int = setting(20, "elements of each module's rod", ge=6, le=100)
    dt_ms: float = setting(
        0.0625,
        "the integrator's step (ms), a divisor of the 100 ms period; the default is the largest whose tip stays "
        "within 0.1 mm of a 10x finer step's and that passes the stress test (docs/robots.md)",
        ge=0.002,
        le=5,
    )
    actuation_high: float = _am_actuation_high()
    distal_gain: float = _am_distal_gain()
    area: float = _am_area("the axial stiffness follows")


@dataclass(frozen=True)
class LSTMSimSettings(Settings):
    """The learned simulator (``lstm-sim``)."""

    model: str = setting("", "folder of a fitted fm-lstm artifact (required)")
    simple: str = setting("", "folder of a fitted fm-ann that bridges the first T steps (Alg. 3); empty: none")
    noise_mm: float = setting(0.0, "read-out noise, standard deviation per axis (mm)", ge=0, le=10)
