"""Ready scenarios: `collide simulate --list` shows them; PRESETS[name] is a Scenario."""

from __future__ import annotations

from dataclasses import replace

from collide.sim.scenario import Q_READY, ContactSpec, Effects, Scenario, Trajectory

# A 2 s rest-to-rest move through the workspace: every joint moves, peak speed ~0.75 rad/s.
Q_TARGET: tuple[float, ...] = (0.8, -0.05, 0.35, -1.85, 0.3, 2.25, 0.3)
MOVE = Trajectory(kind="quintic", q0=Q_READY, q1=Q_TARGET, t0_s=0.3, T_s=2.0)
HOLD = Trajectory(kind="hold", q0=Q_READY)
# Only joint 1 turns: every point of the arm moves horizontally, so a vertical force is orthogonal
# to its velocity (and has no moment about the vertical joint-1 axis): eq. 30.
# The arm reaches out (elbow ~0.5 m from the axis) so the pushed point moves fast (~0.5 m/s).
Q_REACH: tuple[float, ...] = (-0.6, 0.25, 0.0, -1.6, 0.0, 1.85, 0.785)
TURN_J1 = Trajectory(kind="quintic", q0=Q_REACH, q1=(0.6,) + Q_REACH[1:], t0_s=0.3, T_s=2.2)
# Sinusoids around the ready pose, 0.12-0.25 Hz (0.75-1.6 rad/s as in the survey's Fig. 7).
SINE = Trajectory(
    kind="sine",
    q0=Q_READY,
    amplitude=(0.4, 0.3, 0.3, 0.3, 0.4, 0.3, 0.4),
    frequency_hz=(0.12, 0.15, 0.18, 0.2, 0.22, 0.24, 0.25),
    t0_s=0.0,
)


def _impact(link: int, force: float, t: float = 1.2, duration: float = 0.04) -> ContactSpec:
    return ContactSpec(link=link, peak_force_n=force, t_start_s=t, duration_s=duration, profile="half-sine")


def _moving_impact(link: int, force: float) -> Scenario:
    return Scenario(
        name=f"link{link}-impact",
        duration_s=3.0,
        trajectory=MOVE,
        contacts=(_impact(link, force),),
        description=f"40 ms half-sine {force:.0f} N hit on link {link} at t = 1.2 s while all joints move",
    )


def _build() -> dict[str, Scenario]:
    presets: list[Scenario] = [
        replace(_moving_impact(4, 40.0), name="link4-impact"),
        Scenario(
            name="hit-at-rest",
            duration_s=3.0,
            trajectory=HOLD,
            contacts=(ContactSpec(link=4, peak_force_n=40.0, t_start_s=1.0, duration_s=1.0),),
            description="robot holds still; 40 N push on link 4, ramp-hold-release over 1.0-2.0 s",
        ),
        Scenario(
            name="orthogonal-force",
            duration_s=3.0,
            trajectory=TURN_J1,
            contacts=(
                ContactSpec(
                    link=4, peak_force_n=40.0, t_start_s=0.8, duration_s=1.2, direction_world=(0.0, 0.0, -1.0)
                ),
            ),
            description="joint 1 turns; 40 N downward push on link 4, orthogonal to its velocity (eq. 30)",
        ),
        Scenario(
            name="free-motion",
            duration_s=3.0,
            trajectory=MOVE,
            description="collision-free 2 s rest-to-rest move of all joints",
        ),
        Scenario(
            name="flexible-realistic",
            flexible=True,
            duration_s=3.0,
            trajectory=MOVE,
            effects=Effects.realistic(),
            contacts=(ContactSpec(link=4, peak_force_n=60.0, t_start_s=1.2, duration_s=0.4),),
            description="flexible joints, all VII-B effects; 60 N push on link 4 over 1.2-1.6 s while moving",
        ),
        Scenario(
            name="flexible-ideal",
            flexible=True,
            duration_s=3.0,
            trajectory=MOVE,
            contacts=(ContactSpec(link=4, peak_force_n=60.0, t_start_s=1.2, duration_s=0.4),),
            description="flexible joints, no effects; 60 N push on link 4 over 1.2-1.6 s while moving",
        ),
        Scenario(
            name="flexible-free",
            flexible=True,
            duration_s=3.0,
            trajectory=MOVE,
            effects=Effects.realistic(),
            description="flexible joints, all VII-B effects, collision-free move (threshold calibration)",
        ),
        Scenario(
            name="realistic-free",
            duration_s=3.0,
            trajectory=MOVE,
            effects=Effects.realistic(),
            description="rigid, all VII-B effects, collision-free move (threshold calibration)",
        ),
        Scenario(
            name="realistic-impact",
            duration_s=3.0,
            trajectory=MOVE,
            effects=Effects.realistic(),
            contacts=(_impact(4, 50.0),),
            description="rigid, all VII-B effects; 40 ms half-sine 50 N hit on link 4 while moving",
        ),
        Scenario(
            name="sine-free",
            duration_s=4.0,
            trajectory=SINE,
            description="collision-free sinusoids on every joint (survey Fig. 7 style)",
        ),
        Scenario(
            name="multi-contact",
            duration_s=3.0,
            trajectory=MOVE,
            contacts=(
                ContactSpec(link=4, peak_force_n=30.0, t_start_s=0.8, duration_s=0.8),
                ContactSpec(link=6, peak_force_n=20.0, t_start_s=1.2, duration_s=0.8),
            ),
            description="two overlapping pushes while moving: 30 N on link 4 (0.8-1.6 s), 20 N on link 6 (1.2-2.0 s)",
        ),
        Scenario(
            name="link-sweep",
            duration_s=4.0,
            trajectory=SINE,
            contacts=tuple(
                _impact(link, force, t=0.5 + 0.7 * k, duration=0.05)
                for k, (link, force) in enumerate(((3, 50.0), (4, 40.0), (5, 30.0), (6, 25.0), (7, 20.0)))
            ),
            description="one 50 ms hit on each of links 3..7 (50, 40, 30, 25, 20 N), 0.7 s apart, sine motion",
        ),
    ]
    for link, force in ((3, 50.0), (5, 30.0), (6, 25.0), (7, 20.0)):
        presets.append(_moving_impact(link, force))
    return {p.name: p for p in presets}


PRESETS: dict[str, Scenario] = _build()
