"""Isolation on real Panda touches (../shared/datasets/franka-tactile; skipped when absent).

The robot is at rest, so tau_ext = g(q) - tau_J (eq. 16 with dq = 0) with the example-robot-data
model, minus its median over label == 0 (per-joint offsets under 0.6 Nm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from collide.detect import Thresholds, detect_events
from collide.isolate import estimate_event
from collide.robot import RobotModel, load_robot

DATA = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "franka-tactile"
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA}")


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return load_robot("panda")


def _load(name: str, robot: RobotModel):
    a = np.genfromtxt(DATA / name, delimiter=",", names=True)
    a = a[np.argsort(a["time"], kind="stable")]
    a = a[np.concatenate([[True], np.diff(a["time"]) > 0])]  # README: repeated stamps
    q = np.stack([a[f"q{i}"] for i in range(7)], axis=1)
    tau_j = np.stack([a[f"tau_J{i}"] for i in range(7)], axis=1)
    label = a["label"].astype(np.int64)
    mu = robot.gravity(q) - tau_j
    mu -= np.median(mu[label == 0], axis=0)
    t = a["time"] - a["time"][0]
    thr = Thresholds(values=np.maximum(5.0 * mu[label == 0].std(axis=0), 0.3), source="5 sigma at rest")
    events = [e for e in detect_events(t, mu, thr) if label[e.i_detect : e.i_end + 1].any()]
    return t, q, mu, events


def test_touches_on_link6_give_plausible_forces_on_the_mesh(robot: RobotModel) -> None:
    t, q, mu, events = _load("touch_b9.csv", robot)
    assert len(events) >= 12
    points, forces = [], []
    for e in events:
        assert e.link_index == 6  # joints 2, 4 and 6 react, joint 5 and 7 do not
        s = estimate_event(robot, q, mu, t, e.i_detect, e.i_end, e.link_index, k_o=1e6).settled
        assert s.jacobian_rank == 6
        assert s.miss_distance_m == 0.0  # the line of action pierces link 6's mesh
        assert s.fit_residual_nm is not None and s.fit_residual_nm < 0.1 * np.linalg.norm(s.mu)
        points.append(s.contact_point_link_m)
        forces.append(s.force_magnitude_n)
    forces_arr = np.array(forces)
    assert np.all((forces_arr > 5.0) & (forces_arr < 80.0)), forces_arr  # a hand's touch: tens of N
    pts = np.array(points)
    # the same spot touched again and again: the located points cluster within a few cm
    assert np.max(np.linalg.norm(pts - np.median(pts, axis=0), axis=1)) < 0.03


def test_touches_on_proximal_links_give_no_misleading_numbers(robot: RobotModel) -> None:
    t, q, mu, events = _load("touch_c3.csv", robot)
    assert len(events) >= 12
    for e in events:
        assert e.link_index <= 5
        s = estimate_event(robot, q, mu, t, e.i_detect, e.i_end, e.link_index, k_o=1e6).settled
        assert s.jacobian_rank == e.link_index
        assert s.unobservable is not None
        assert s.contact_point_world_m is None and s.force_world_n is None
        # the observable part of the wrench is still reported and explains mu
        assert s.wrench_link is not None and np.linalg.norm(s.wrench_link[:3]) > 1.0
