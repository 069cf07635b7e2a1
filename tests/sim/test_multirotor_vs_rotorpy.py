"""Our multirotor against RotorPy's (rotor speeds, aero wrench, RK45): same velocity step,
same trajectories, with our parameters set from RotorPy's Hummingbird.

RotorPy costs about 2 s of wall time per simulated second at 200 Hz, far too slow for
fast mode; this test is why our explicit model may stand in for it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

rotorpy_multirotor = pytest.importorskip("rotorpy.vehicles.multirotor")
hummingbird = pytest.importorskip("rotorpy.vehicles.hummingbird_params")
Rotation = pytest.importorskip("scipy.spatial.transform").Rotation

from dynmarker.sim.multirotor import AirframeParams  # noqa: E402
from dynmarker.sim.vehicle import Vehicle, VehicleParams, VelocityCommand  # noqa: E402


def _pair(cmd_v: np.ndarray, seconds: float = 2.0, dt: float = 0.005):
    qp = dict(hummingbird.quad_params)
    rp = rotorpy_multirotor.Multirotor(qp, control_abstraction="cmd_vel", aero=True)
    hover_radps = math.sqrt(qp["mass"] * 9.81 / 4 / qp["k_eta"])
    s = {k: np.array(v, dtype=float) for k, v in rp.initial_state.items()}
    s["x"] = np.array([0.0, 0.0, 2.0])
    s["rotor_speeds"] = np.full(4, hover_radps)
    # RotorPy's attitude PD on the inertia-normalised error: omega^2 = kp, 2 zeta omega = kd.
    omega = math.sqrt(qp["kp_att"])
    air = AirframeParams(
        att_omega_radps=omega,
        att_zeta=qp["kd_att"] / (2 * omega),
        motor_tau_s=qp["tau_m"],
        # Rotor drag (H force) of 4 rotors at hover speed is linear in airspeed;
        # the frame's parasitic drag is quadratic.
        drag_linear_per_s=4 * hover_radps * qp["k_d"] / qp["mass"],
        drag_quadratic_per_m=qp["c_Dx"] / qp["mass"],
        max_tilt_rad=math.radians(80),
        max_thrust_g=5.0,
    )
    vp = VehicleParams(
        tau_s=1.0 / qp["k_v"],  # RotorPy's cmd_vel is a P loop on world velocity
        vel_i_gain_per_s2=0.0,
        max_acc_xy_mps2=100.0,
        max_acc_z_mps2=100.0,
        max_speed_xy_mps=5.0,
        command_timeout_s=1e9,
        airframe=air,
    )
    ours = Vehicle(np.array([0.0, 0.0, 2.0]), 0.0, vp)
    ours.command(VelocityCommand(tuple(cmd_v.tolist())))
    rows = []
    for _ in range(round(seconds / dt)):
        s = rp.step(s, {"cmd_v": cmd_v}, dt)
        ours.step(dt)
        R_rp = Rotation.from_quat(s["q"]).as_matrix()
        rows.append(
            (
                *s["v"],
                math.degrees(math.asin(R_rp[0, 2])),  # pitch at yaw 0, roll ~0
                math.degrees(math.atan2(R_rp[2, 1], R_rp[2, 2])),  # roll
                *ours.state.v_world_mps,
                math.degrees(ours.state.pitch_rad),
                math.degrees(ours.state.roll_rad),
            )
        )
    return np.array(rows)


@pytest.mark.parametrize("cmd", [(1.0, 0.0, 0.0), (0.0, -0.8, 0.0)])
def test_velocity_step_matches_rotorpy(cmd):
    r = _pair(np.array(cmd))
    rp_v, rp_att = r[:, 0:3], r[:, 3:5]
    our_v, our_att = r[:, 5:8], r[:, 8:10]
    # Steady state (the last 0.5 s): drag balance and its tilt agree closely.
    np.testing.assert_allclose(our_v[-100:], rp_v[-100:], atol=0.005)
    np.testing.assert_allclose(our_att[-100:], rp_att[-100:], atol=0.15)
    # The transient: same rise, same peak tilt (RotorPy's SO(3) attitude error and
    # rotor-speed lag differ in detail from our Euler-angle second order).
    rms = float(np.sqrt(np.mean(np.sum((our_v - rp_v) ** 2, axis=1))))
    assert rms < 0.05
    axis = 0 if cmd[0] else 1
    peak_rp = np.max(np.abs(rp_att[:, axis]))
    peak_ours = np.max(np.abs(our_att[:, axis]))
    assert peak_ours == pytest.approx(peak_rp, abs=4.0)
    assert peak_rp > 15.0  # a real step: it leans hard
    # Same sign convention for the tilt (forward: pitch > 0; world -y at yaw 0: roll > 0).
    assert np.sign(our_att[40, axis]) == np.sign(rp_att[40, axis]) != 0
