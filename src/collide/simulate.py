"""Ground-truth logs: Pinocchio forward dynamics, contacts on link meshes, VII-B effects, MCAP writer.

The public API (the implementation lives in collide.sim):
    from collide.simulate import Scenario, ContactSpec, Effects, PRESETS, simulate, write_log
    res = simulate(PRESETS["link4-impact"], seed=0)
    write_log(res, "hit.mcap")
"""

from __future__ import annotations

from collide.sim.dynamics import LOG_START_NS, SimulationResult, simulate
from collide.sim.presets import PRESETS
from collide.sim.scenario import (
    EFFECT_NAMES,
    EFFECT_PRESETS,
    Q_READY,
    ContactSpec,
    Effects,
    Scenario,
    Trajectory,
)
from collide.sim.writer import bindings, write_log

__all__ = [
    "EFFECT_NAMES",
    "EFFECT_PRESETS",
    "LOG_START_NS",
    "PRESETS",
    "Q_READY",
    "ContactSpec",
    "Effects",
    "Scenario",
    "SimulationResult",
    "Trajectory",
    "bindings",
    "simulate",
    "write_log",
]
