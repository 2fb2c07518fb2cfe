"""Ground-truth logs: Pinocchio forward dynamics, contacts on link meshes, VII-B effects, MCAP writer.

The public API (the implementation lives in collide.sim):
    from collide.simulate import Scenario, ContactSpec, Effects, PRESETS, simulate, write_log
    res = simulate(PRESETS["link4-impact"], seed=0)
    write_log(res, "hit.mcap")
Other arms (collide.robot.ROBOT_NAMES, or a RobotModel from load_urdf):
    res = simulate(Scenario(robot="ur5", contacts=(ContactSpec(link="forearm_link"),)))
    res = simulate(preset("link4-impact", "xarm7"))      # presets_for(robot) lists them
    res = simulate(Scenario(), robot=load_urdf("arm.urdf", package_dirs=[...]))
"""

from __future__ import annotations

from collide.sim.dynamics import LOG_START_NS, SimulationResult, simulate
from collide.sim.presets import PRESETS, preset, presets_for, presets_with_reasons
from collide.sim.robots import (
    Q_READY,
    JointDefaults,
    RobotDefaults,
    RobotPoses,
    robot_defaults,
)
from collide.sim.scenario import (
    EFFECT_NAMES,
    EFFECT_PRESETS,
    ContactSpec,
    Effects,
    Scenario,
    Trajectory,
)
from collide.sim.writer import bindings, write_log, write_mcap

__all__ = [
    "EFFECT_NAMES",
    "EFFECT_PRESETS",
    "LOG_START_NS",
    "PRESETS",
    "Q_READY",
    "ContactSpec",
    "Effects",
    "JointDefaults",
    "RobotDefaults",
    "RobotPoses",
    "Scenario",
    "SimulationResult",
    "Trajectory",
    "bindings",
    "preset",
    "presets_for",
    "presets_with_reasons",
    "robot_defaults",
    "simulate",
    "write_log",
    "write_mcap",
]
