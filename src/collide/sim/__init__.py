"""Ground-truth simulator: Pinocchio forward dynamics of a rigid or flexible-joint arm under
PD + gravity control, contacts on link meshes, the survey's realistic effects, MCAP logs."""

from __future__ import annotations

from collide.sim.dynamics import SimulationResult, simulate
from collide.sim.scenario import (
    EFFECT_NAMES,
    EFFECT_PRESETS,
    ContactSpec,
    Effects,
    Scenario,
    Trajectory,
)

__all__ = [
    "EFFECT_NAMES",
    "EFFECT_PRESETS",
    "ContactSpec",
    "Effects",
    "Scenario",
    "SimulationResult",
    "Trajectory",
    "simulate",
]
