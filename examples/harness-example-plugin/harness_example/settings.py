"""Settings of the example plugins (light: no torch, so `harness plugins --json` can read them)."""

from dataclasses import dataclass

from harness import Settings, setting


@dataclass(frozen=True)
class PointArmSettings(Settings):
    stiffness: float = setting(8.0, "spring pulling the mass to its goal (N/m)", gt=0, le=1000)
    damping: float = setting(0.8, "viscous damping (N s/m)", ge=0, le=100)
    mass: float = setting(0.1, "the point mass (kg)", gt=0, le=10)


@dataclass(frozen=True)
class ProportionalSettings(Settings):
    gain: float = setting(0.5, "feedback gain on the tip error (0: feed-forward only)", ge=0, le=10)
