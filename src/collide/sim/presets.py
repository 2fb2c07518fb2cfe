"""Ready scenarios: `collide simulate --list` shows them; PRESETS[name] is a Panda Scenario.

`presets_for(robot)` builds the same set for any arm from its poses (collide.sim.robots): the
moves start at its ready pose, the joint-1 turn at its reaching pose; a preset that hits a link
the robot does not have (link7-impact on a 6-DoF UR) or needs a vertical joint-1 axis it lacks
(orthogonal-force) is left out, and `preset(name, robot)` says why.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from collide.errors import ConfigError
from collide.robot import RobotModel, load_robot
from collide.sim.robots import (
    _TUNED_POSES,
    RobotPoses,
    is_panda,
    robot_defaults,
)
from collide.sim.scenario import ContactSpec, Effects, Scenario, Trajectory

_PANDA = _TUNED_POSES["panda"]
SWEEP = ((3, 50.0), (4, 40.0), (5, 30.0), (6, 25.0), (7, 20.0))  # link-sweep: link, force [N]
SINGLE = ((3, 50.0), (5, 30.0), (6, 25.0), (7, 20.0))  # link<i>-impact besides link 4


def _impact(link: int, force: float, t: float = 1.2, duration: float = 0.04) -> ContactSpec:
    return ContactSpec(link=link, peak_force_n=force, t_start_s=t, duration_s=duration, profile="half-sine")


def _build(robot: str, n: int, poses: RobotPoses, vertical_joint1: bool) -> tuple[dict[str, Scenario], dict[str, str]]:
    """The presets for one robot, and the reason each left-out preset is missing."""
    ready = poses.ready
    # A 2 s rest-to-rest move through the workspace: every joint moves (Panda: peak ~0.75 rad/s).
    move = Trajectory(kind="quintic", q0=ready, q1=poses.target, t0_s=0.3, T_s=2.0)
    hold = Trajectory(kind="hold", q0=ready)
    # Only joint 1 turns: every point of the arm moves horizontally, so a vertical force is
    # orthogonal to its velocity (and has no moment about the vertical joint-1 axis): eq. 30.
    # The arm reaches out (Panda: elbow ~0.5 m from the axis), so the pushed point moves fast.
    reach = poses.reach
    turn = Trajectory(kind="quintic", q0=reach, q1=(reach[0] + poses.turn_rad,) + reach[1:], t0_s=0.3, T_s=2.2)
    # Sinusoids around the ready pose (Panda: 0.12-0.25 Hz, 0.75-1.6 rad/s as in the survey's Fig. 7).
    sine = Trajectory(
        kind="sine", q0=ready, amplitude=poses.sine_amplitude, frequency_hz=poses.sine_frequency_hz, t0_s=0.0
    )

    def moving_impact(link: int, force: float) -> Scenario:
        return Scenario(
            name=f"link{link}-impact",
            robot=robot,
            duration_s=3.0,
            trajectory=move,
            contacts=(_impact(link, force),),
            description=f"40 ms half-sine {force:.0f} N hit on link {link} at t = 1.2 s while all joints move",
        )

    presets: list[Scenario] = [
        moving_impact(4, 40.0),
        Scenario(
            name="hit-at-rest",
            robot=robot,
            duration_s=3.0,
            trajectory=hold,
            contacts=(ContactSpec(link=4, peak_force_n=40.0, t_start_s=1.0, duration_s=1.0),),
            description="robot holds still; 40 N push on link 4, ramp-hold-release over 1.0-2.0 s",
        ),
        Scenario(
            name="orthogonal-force",
            robot=robot,
            duration_s=3.0,
            trajectory=turn,
            contacts=(
                ContactSpec(link=4, peak_force_n=40.0, t_start_s=0.8, duration_s=1.2, direction_world=(0.0, 0.0, -1.0)),
            ),
            description="joint 1 turns; 40 N downward push on link 4, orthogonal to its velocity (eq. 30)",
        ),
        Scenario(
            name="free-motion",
            robot=robot,
            duration_s=3.0,
            trajectory=move,
            description="collision-free 2 s rest-to-rest move of all joints",
        ),
        Scenario(
            name="flexible-realistic",
            robot=robot,
            flexible=True,
            duration_s=3.0,
            trajectory=move,
            effects=Effects.realistic(),
            contacts=(ContactSpec(link=4, peak_force_n=60.0, t_start_s=1.2, duration_s=0.4),),
            description="flexible joints, all VII-B effects; 60 N push on link 4 over 1.2-1.6 s while moving",
        ),
        Scenario(
            name="flexible-ideal",
            robot=robot,
            flexible=True,
            duration_s=3.0,
            trajectory=move,
            contacts=(ContactSpec(link=4, peak_force_n=60.0, t_start_s=1.2, duration_s=0.4),),
            description="flexible joints, no effects; 60 N push on link 4 over 1.2-1.6 s while moving",
        ),
        Scenario(
            name="flexible-free",
            robot=robot,
            flexible=True,
            duration_s=3.0,
            trajectory=move,
            effects=Effects.realistic(),
            description="flexible joints, all VII-B effects, collision-free move (threshold calibration)",
        ),
        Scenario(
            name="realistic-free",
            robot=robot,
            duration_s=3.0,
            trajectory=move,
            effects=Effects.realistic(),
            description="rigid, all VII-B effects, collision-free move (threshold calibration)",
        ),
        Scenario(
            name="realistic-impact",
            robot=robot,
            duration_s=3.0,
            trajectory=move,
            effects=Effects.realistic(),
            contacts=(_impact(4, 50.0),),
            description="rigid, all VII-B effects; 40 ms half-sine 50 N hit on link 4 while moving",
        ),
        Scenario(
            name="sine-free",
            robot=robot,
            duration_s=4.0,
            trajectory=sine,
            description="collision-free sinusoids on every joint (survey Fig. 7 style)",
        ),
        Scenario(
            name="multi-contact",
            robot=robot,
            duration_s=3.0,
            trajectory=move,
            contacts=(
                ContactSpec(link=4, peak_force_n=30.0, t_start_s=0.8, duration_s=0.8),
                ContactSpec(link=6, peak_force_n=20.0, t_start_s=1.2, duration_s=0.8),
            ),
            description="two overlapping pushes while moving: 30 N on link 4 (0.8-1.6 s), 20 N on link 6 (1.2-2.0 s)",
        ),
    ]
    sweep = tuple(s for s in SWEEP if s[0] <= n)
    last = sweep[-1][0] if sweep else 0
    forces = ", ".join(f"{f:.0f}" for _, f in sweep)
    presets.append(
        Scenario(
            name="link-sweep",
            robot=robot,
            duration_s=4.0,
            trajectory=sine,
            contacts=tuple(
                _impact(link, force, t=0.5 + 0.7 * k, duration=0.05) for k, (link, force) in enumerate(sweep)
            ),
            description=f"one 50 ms hit on each of links 3..{last} ({forces} N), 0.7 s apart, sine motion",
        )
    )
    for link, force in SINGLE:
        presets.append(moving_impact(link, force))

    missing: dict[str, str] = {}
    out: dict[str, Scenario] = {}
    for p in presets:
        links = [int(c.link) for c in p.contacts]
        if links and max(links) > n:
            missing[p.name] = f"it hits link {max(links)} and robot '{robot}' has {n} links"
        elif p.name == "link-sweep" and len(sweep) < 2:
            missing[p.name] = f"robot '{robot}' has fewer than 4 links"
        elif p.name == "orthogonal-force" and not (vertical_joint1 and poses.turn_rad > 0):
            missing[p.name] = f"it needs a vertical joint-1 axis that can turn, which robot '{robot}' lacks"
        else:
            out[p.name] = p
    return out, missing


def _joint1_vertical(robot: RobotModel, q: tuple[float, ...]) -> bool:
    model, data = robot.model, robot.data
    pin.computeJointJacobians(model, data, np.asarray(q, dtype=np.float64))
    J = pin.getJointJacobian(model, data, 1, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    axis = J[3:, 0]
    return bool(np.linalg.norm(axis) > 0.5 and abs(axis[2]) > 0.999 * np.linalg.norm(axis))


def presets_with_reasons(robot: str | RobotModel) -> tuple[dict[str, Scenario], dict[str, str]]:
    """(presets, {left-out preset: why}) for a built-in robot name or a RobotModel."""
    if isinstance(robot, str) and robot == "panda":
        return PRESETS, {}
    model = load_robot(robot) if isinstance(robot, str) else robot
    if is_panda(model):
        return PRESETS, {}
    poses = robot_defaults(model).poses
    return _build(model.name, model.n, poses, _joint1_vertical(model, poses.reach))


def presets_for(robot: str | RobotModel) -> dict[str, Scenario]:
    """The presets for a built-in robot name or a RobotModel (load_urdf), Scenario.robot set."""
    return presets_with_reasons(robot)[0]


def preset(name: str, robot: str | RobotModel = "panda") -> Scenario:
    """One preset for one robot.

    Raises:
        ConfigError: unknown preset, or one this robot cannot run (with the reason).
    """
    presets, missing = presets_with_reasons(robot)
    if name in presets:
        return presets[name]
    robot_name = robot if isinstance(robot, str) else robot.name
    if name in missing:
        raise ConfigError(
            f"preset '{name}' is not available for robot '{robot_name}': {missing[name]}; "
            f"use one of {', '.join(presets)}"
        )
    raise ConfigError(f"unknown preset '{name}' (known: {', '.join(presets)}); see collide simulate --list")


PRESETS: dict[str, Scenario] = _build("panda", 7, _PANDA, True)[0]
