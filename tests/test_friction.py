"""Friction model: identification from collision-free logs, compensation in the monitors, TOML.

Simulated logs (collide.sim) carry link-side Coulomb friction tau_F = F_c tanh(dq / 0.02 rad/s),
the same on every joint, no viscous term; a synthetic inverse-dynamics log carries per-joint
viscous + Coulomb friction exactly (tau_m = M ddq + C dq + g + tau_F, eq. 1).
"""

from __future__ import annotations

import tomllib
from dataclasses import replace

import numpy as np
import pytest

from collide.errors import ConfigError, MonitorError
from collide.friction import FrictionModel, friction_regressors, identify_friction, observed_regressors
from collide.io.read import read_log
from collide.monitors import MonitorSettings, get_monitor
from collide.monitors.common import friction_compensated, torque_signal
from collide.monitors.momentum import momentum_residual
from collide.signals import Recording
from collide.simulate import PRESETS, Effects, Scenario, Trajectory, simulate, write_log

SETTINGS = MonitorSettings()  # k_O = 50 s^-1, beta by RNEA
F_C_SIM = 0.5  # the simulator's link-side Coulomb friction [Nm] (the survey's VII-B value)
# Every joint swings both ways at 1.0-1.6 Hz (peak |dq| 1.4-2.2 rad/s) after a 1 s blend-in.
SWING = Trajectory(kind="sine", amplitude=0.25, frequency_hz=(1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6), t0_s=0.0)


def _sim(panda, seed: int, effects: Effects) -> Recording:
    sc = Scenario(name="swing", duration_s=2.0, rate_hz=500.0, trajectory=SWING, effects=effects)
    return simulate(sc, seed=seed, robot=panda).recording


@pytest.fixture(scope="module")
def friction_logs(panda, tmp_path_factory):
    """Two collision-free logs with Coulomb friction and 0.3 Nm torque noise, through MCAP."""
    effects = Effects(link_friction_nm=F_C_SIM, torque_noise_nm=0.3)
    folder = tmp_path_factory.mktemp("friction")
    out = []
    for seed in (0, 1):
        sc = Scenario(name="swing", duration_s=2.0, rate_hz=500.0, trajectory=SWING, effects=effects)
        path = write_log(simulate(sc, seed=seed, robot=panda), folder / f"swing{seed}.mcap")
        out.append(read_log(path, joint_names=panda.joint_names))
    return out


@pytest.fixture(scope="module")
def frictionless_logs(panda):
    effects = Effects(torque_noise_nm=0.3)
    return [_sim(panda, seed, effects) for seed in (0, 1)]


def _residual(panda, rec: Recording, settings: MonitorSettings) -> np.ndarray:
    tau, _ = friction_compensated(rec["tau_m"], rec["dq"], settings)
    return momentum_residual(panda, rec["q"], rec["dq"], tau, rec.dt_s, settings)


def _inverse_dynamics_log(panda, model: FrictionModel, still: int | None = None) -> Recording:
    """A 2 s, 1 kHz rigid log with tau_m = M ddq + C dq + g + tau_F(dq) exactly (eq. 1), no contact."""
    t = np.arange(2001) * 1e-3
    w = 2 * np.pi * np.array([0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2])
    amp = np.full(7, 0.3)
    if still is not None:
        amp[still] = 0.0
    q0 = np.array([0.0, -0.35, 0.0, -2.2, 0.0, 1.9, 0.785])
    q = q0 + amp * np.sin(w * t[:, None])
    dq = amp * w * np.cos(w * t[:, None])
    ddq = -amp * w**2 * np.sin(w * t[:, None])
    tau = panda.inverse_dynamics(q, dq, ddq) + model.torque(dq)
    t_ns = (t * 1e9).round().astype(np.int64)
    return Recording(t_ns=t_ns, signals={"q": q, "dq": dq, "tau_m": tau}, joint_names=panda.joint_names)


TRUE = FrictionModel(
    viscous=(0.3, 0.25, 0.2, 0.15, 0.1, 0.05, 0.02),
    coulomb=(0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2),
    velocity=(0.02,) * 7,
)


def test_identification_recovers_the_simulators_coulomb_friction(panda, friction_logs):
    model = identify_friction(friction_logs[:1], panda, SETTINGS)
    # Stated tolerance: F_c within 0.05 Nm of the simulated 0.5 Nm (measured: 0.021 at worst),
    # |F_v| < 0.03 Nm s/rad (sim: 0; measured 0.015), under 0.3 Nm uniform torque noise, 2 s log.
    assert np.abs(np.array(model.coulomb) - F_C_SIM).max() < 0.05, model.coulomb
    assert np.abs(model.viscous).max() < 0.03, model.viscous
    assert all(0.01 <= v <= 0.05 for v in model.velocity), model.velocity  # sim: 0.02 rad/s
    assert len(model.fit_rms) == 7 and max(model.fit_rms) < 0.1


def test_high_pass_stage_sees_friction_under_a_payload_error(panda):
    """A 2x hand mass leaves model errors larger than the friction at the motion's frequencies:
    one unfiltered fit takes them for friction; the high-passed Coulomb stage does not."""
    rec = _sim(panda, 0, Effects(link_friction_nm=F_C_SIM, ee_mass_factor=2.0))
    model = identify_friction([rec], panda, replace(SETTINGS, options={"friction_highpass_hz": 8.0}))
    good = [i for i in range(7) if i + 1 not in model.unidentified]
    assert set(good) >= {2, 3, 4, 5, 6}  # joints 3-7 (measured: 1 and 2 left at 0, payload-dominated)
    assert np.abs(np.array(model.coulomb)[good] - F_C_SIM).max() < 0.06, model.coulomb  # measured 0.047
    assert all(model.coulomb[i - 1] == 0.0 and model.viscous[i - 1] == 0.0 for i in model.unidentified)
    plain = identify_friction([rec], panda, SETTINGS)  # default: one unfiltered fit
    assert np.abs(np.array(plain.coulomb) - F_C_SIM)[2:].max() > 0.15, plain.coulomb  # measured 0.5 (j4: 0)


def test_identification_on_a_slow_rest_to_rest_move(panda):
    """Each joint moves once, one way (the free-motion preset, peak 0.28-0.76 rad/s): no velocity
    reversal, yet the default fit finds F_c (the high-passed option is off by 0.13 Nm here)."""
    effects = Effects(link_friction_nm=F_C_SIM, torque_noise_nm=0.05)
    sc = replace(PRESETS["free-motion"], rate_hz=500.0, effects=effects)
    rec = simulate(sc, seed=2, robot=panda).recording
    model = identify_friction([rec], panda, SETTINGS)
    assert np.abs(np.array(model.coulomb) - F_C_SIM).max() < 0.05, model.coulomb
    assert max(model.viscous) < 0.05, model.viscous


def test_identification_recovers_per_joint_viscous_and_coulomb(panda):
    model = identify_friction([_inverse_dynamics_log(panda, TRUE)], panda, SETTINGS)
    np.testing.assert_allclose(model.coulomb, TRUE.coulomb, rtol=0.005)  # measured 1e-4
    np.testing.assert_allclose(model.viscous, TRUE.viscous, rtol=0.005, atol=0.001)
    assert model.velocity == TRUE.velocity


def test_compensation_shrinks_the_residual_on_a_held_out_log(panda, friction_logs):
    model = identify_friction(friction_logs[:1], panda, SETTINGS)
    held_out = friction_logs[1]
    raw = np.abs(_residual(panda, held_out, SETTINGS)).max(axis=0)
    comp = np.abs(_residual(panda, held_out, replace(SETTINGS, friction=model))).max(axis=0)
    assert raw.min() > 0.5  # the Coulomb friction plus noise bounds the uncompensated residual
    assert comp.max() < 0.2  # measured 0.10-0.13 Nm: the filtered noise is what is left
    assert (comp < 0.35 * raw).all(), (raw, comp)


def test_compensation_is_the_observed_regressors_times_the_parameters(panda, friction_logs):
    """The observer is linear in its input: r(tau - Phi theta) = r(tau) + Phi~ theta exactly."""
    rec = friction_logs[0]
    model = TRUE
    r0 = _residual(panda, rec, SETTINGS)
    r1 = _residual(panda, rec, replace(SETTINGS, friction=model))
    phi = friction_regressors(rec["dq"], np.asarray(model.velocity))
    theta = np.stack([model.viscous, model.coulomb], axis=-1)  # (n, 2)
    predicted = r0 + np.einsum("kia,ia->ki", observed_regressors(phi, rec.dt_s, SETTINGS.k_o), theta)
    assert np.abs(r1 - predicted).max() < 1e-9


def test_compensation_leaves_a_frictionless_log_unchanged(panda, frictionless_logs):
    model = identify_friction(frictionless_logs[:1], panda, SETTINGS)
    assert max(model.coulomb) < 0.05 and max(model.viscous) < 0.02, model  # measured 0, 0.004
    held_out = frictionless_logs[1]
    raw = np.abs(_residual(panda, held_out, SETTINGS)).max(axis=0)
    comp = np.abs(_residual(panda, held_out, replace(SETTINGS, friction=model))).max(axis=0)
    assert raw.max() < 0.2  # filtered 0.3 Nm noise
    assert np.abs(comp - raw).max() < 0.05, (raw, comp)  # measured 0.007 Nm


def test_a_joint_that_does_not_move_is_a_config_error(panda):
    rec = _inverse_dynamics_log(panda, TRUE, still=2)
    with pytest.raises(ConfigError, match=r"joint 3 .* barely moves.*record motion that moves every joint"):
        identify_friction([rec], panda, SETTINGS)


def test_identification_refuses_no_logs_and_too_short_logs(panda):
    with pytest.raises(ConfigError, match="at least one"):
        identify_friction([], panda, SETTINGS)
    rec = _inverse_dynamics_log(panda, TRUE)
    short = Recording(
        t_ns=rec.t_ns[:100], signals={k: v[:100] for k, v in rec.signals.items()}, joint_names=rec.joint_names
    )
    with pytest.raises(ConfigError, match="longer logs"):
        identify_friction([short], panda, SETTINGS)
    with pytest.raises(ConfigError, match="friction_velocity"):
        identify_friction([rec], panda, replace(SETTINGS, options={"friction_velocity": "fast"}))


def test_fixed_smoothing_velocity_option(panda):
    model = identify_friction(
        [_inverse_dynamics_log(panda, TRUE)], panda, replace(SETTINGS, options={"friction_velocity": 0.05})
    )
    assert model.velocity == (0.05,) * 7


def test_toml_round_trip(tmp_path):
    model = replace(TRUE, source="identified", fit_rms=(0.1,) * 7)
    table = model.to_toml()
    assert set(table) == {"viscous", "coulomb", "velocity"} and all(len(v) == 7 for v in table.values())
    text = "[friction]\n" + "".join(f"{k} = {v!r}\n" for k, v in table.items())
    (tmp_path / "thresholds.toml").write_text(text)
    back = FrictionModel.from_toml(tomllib.loads((tmp_path / "thresholds.toml").read_text())["friction"], 7)
    assert back == model  # parameters exactly (repr of a float round-trips)
    dq = np.linspace(-1.0, 1.0, 14).reshape(2, 7)
    np.testing.assert_array_equal(back.torque(dq), model.torque(dq))
    scalar = FrictionModel.from_toml({"coulomb": [0.5] * 7, "velocity": 0.02}, 7)
    assert scalar.viscous == (0.0,) * 7 and scalar.velocity == (0.02,) * 7


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"coulomb": [0.5] * 6}, "expected 7 numbers"),
        ({"coulomb": [0.5] * 6 + ["x"]}, "expected 7 numbers"),
        ({"coulomb": "0.5"}, "expected 7 numbers"),
        ({"coulomb": [0.5] * 6 + [-0.1]}, "dissipative"),
        ({"coulomb": [0.5] * 7, "velocity": [0.02] * 6 + [0.0]}, "velocity"),
        ({"velocity": 0.02}, "needs viscous"),
        ({"coulomb": [0.5] * 7, "colomb": [0.5] * 7}, "unknown keys"),
        ([0.5] * 7, "must be a table"),
    ],
)
def test_malformed_toml_table_is_a_config_error(table, match):
    with pytest.raises(ConfigError, match=match):
        FrictionModel.from_toml(table, 7)


def test_friction_torque_opposes_motion_and_matches_the_simulator():
    model = FrictionModel(viscous=(0.1, 0.0), coulomb=(0.5, 0.5), velocity=(0.02, 0.02))
    dq = np.array([[1.0, -1.0], [-0.5, 0.0]])
    tau = model.torque(dq)
    assert (tau * dq >= 0).all()  # dissipative, eq. 1: tau_F(dq) dq >= 0
    np.testing.assert_allclose(tau[0], [0.1 + 0.5 * np.tanh(50.0), -0.5 * np.tanh(50.0)])
    assert tau[1, 1] == 0.0


def test_torque_signal_compensates_and_says_so(panda, friction_logs):
    rec = friction_logs[0]
    settings = replace(SETTINGS, friction=TRUE)
    tau, note = torque_signal(rec, settings)
    np.testing.assert_allclose(tau, rec["tau_m"] - TRUE.torque(rec["dq"]))
    assert "friction compensated" in note
    raw, raw_note = torque_signal(rec, settings, compensate=False)
    assert raw is rec["tau_m"] and "friction" not in raw_note
    result = get_monitor("velocity").run(rec, panda, settings)  # a model-based monitor on torque_signal
    assert any("friction compensated" in n for n in result.notes)
    wrong = replace(SETTINGS, friction=FrictionModel(viscous=(0.0,), coulomb=(0.5,), velocity=(0.02,)))
    with pytest.raises(MonitorError, match="1 joints, the torque 7"):
        torque_signal(rec, wrong)


def test_the_momentum_monitor_compensates_through_the_settings(panda, friction_logs):
    """The registered observer (not only momentum_residual) applies settings.friction, and says so."""
    model = identify_friction(friction_logs[:1], panda, SETTINGS)
    held_out = friction_logs[1]
    monitor = get_monitor("momentum")  # link-momentum shares its _observe (eq. 67 with tau_J)
    raw = monitor.run(held_out, panda, SETTINGS)
    comp = monitor.run(held_out, panda, replace(SETTINGS, friction=model))
    assert any("friction compensated" in n for n in comp.notes)
    assert not any("friction" in n for n in raw.notes)
    np.testing.assert_allclose(comp.residual, _residual(panda, held_out, replace(SETTINGS, friction=model)), atol=1e-9)
    assert np.abs(comp.residual).max() < 0.35 * np.abs(raw.residual).max()


def test_torque_tube_stays_raw_with_friction_set(panda, friction_logs):
    """The tube compares raw runs with raw runs: friction is the same in both and cancels."""
    rec, ref = friction_logs
    plain = replace(SETTINGS, reference_runs=(ref,))
    tube = get_monitor("torque-tube")
    if tube.missing(rec, plain) is not None:
        pytest.skip(f"torque-tube cannot run here: {tube.missing(rec, plain)}")
    with_friction = replace(plain, friction=TRUE)
    np.testing.assert_array_equal(tube.run(rec, panda, plain).residual, tube.run(rec, panda, with_friction).residual)
