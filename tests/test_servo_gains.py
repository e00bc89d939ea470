"""Gains from the probe: the full response matrix, every actuator countering the others."""

from dataclasses import replace

import numpy as np

from obik_vision.control.mapping import gains_from_probe, mapping_from_response
from obik_vision.control.pid import PID

# a light hinge carried by a heavy slider, as a generated mechanism's probe measured them (joint
# accelerations per unit input, (J, A)): the slider's push flings the hinge, the hinge's motor is
# 6000 times stronger on its joint than the slider's on its own
ACCEL = np.array([[1.3, 12.5], [-3.87, 7915.0]])
EARLY_S, PUSH_S, PERIOD_S = 2 / 30, 6 / 30, 1 / 30


def _probed():
    mapping = mapping_from_response((ACCEL * PUSH_S**2 / 2).T)
    return replace(mapping, early_response=(ACCEL * EARLY_S**2 / 2).T, early_s=EARLY_S, push_s=PUSH_S)


def _servo(kp, ki, kd, mapping, pull=(0.0, 0.0), accel=ACCEL, seconds=15.0, steps=20):
    """Errors (T, 2) of the joints of ``q'' = accel u + pull`` (a constant pull: gravity, a spring
    held out) from rest at 0 to the goal (0.1 m, -0.2 rad), the command held over each camera period."""
    goal = np.array([0.1, -0.2])
    q, v = np.zeros(2), np.zeros(2)
    pid = PID(kp, ki, kd, np.full(2, np.inf))
    out = []
    for _ in range(int(seconds / PERIOD_S)):
        u = mapping.inputs(pid.command(goal - q, v, PERIOD_S), 2)
        for _ in range(steps):  # (the mechanism between frames)
            v = v + (accel @ u + np.asarray(pull)) * PERIOD_S / steps
            q = q + v * PERIOD_S / steps
        out.append(q.copy())
    return np.array(out) - goal


def _settled(err) -> bool:
    """Within 1 mm / 0.1 deg over the last 2 s."""
    return bool((np.abs(err[-60:]) < [1e-3, np.radians(0.1)]).all())


def test_the_inputs_undo_the_coupling_the_probe_measured():
    kp, ki, kd, mapping = gains_from_probe(_probed(), 0.5)
    np.testing.assert_allclose(mapping.input_matrix @ ACCEL, np.eye(2), atol=1e-9)
    omega = 2 * np.pi * 0.5
    np.testing.assert_allclose([kp, ki, kd], [[3 * omega**2] * 2, [omega**3] * 2, [3 * omega] * 2])


def test_a_light_hinge_on_a_heavy_slider_settles_under_gravity():
    """Gravity pulls the hinge with a force no probe of a few frames sees: with the integrator
    both joints settle within 1 mm and 0.1 deg in 15 s; as PD they never do."""
    pull = np.array([0.0, -200.0])  # (rad/s^2 on the hinge: a 6 cm link under gravity)
    kp, ki, kd, mapping = gains_from_probe(_probed(), 0.5)
    assert _settled(_servo(kp, ki, kd, mapping, pull))
    assert not _settled(_servo(kp, 0 * ki, kd, mapping, pull))


def test_coupled_joints_settle_where_a_loop_per_joint_is_slow():
    """Two joints that move almost together under either actuator (inverse inertia with a 0.95
    correlation): with every actuator countering the other both settle; sized by each joint's
    own response alone, their difference is driven 20 times slower than their sum and has not
    settled in 15 s."""
    from obik_vision.control.mapping import ActuatorMapping

    accel = np.array([[1.0, 0.95], [0.95, 1.0]]) * 50.0
    response = (accel * PUSH_S**2 / 2).T
    probed = ActuatorMapping(
        np.arange(2), np.ones(2), np.full(2, 10.0), response, (accel * EARLY_S**2 / 2).T, EARLY_S, PUSH_S
    )
    kp, ki, kd, mapping = gains_from_probe(probed, 0.5)
    assert _settled(_servo(kp, ki, kd, mapping, accel=accel))
    per_joint = replace(mapping, input_matrix=np.diag(1.0 / np.diag(accel)))
    assert not _settled(_servo(kp, ki, kd, per_joint, accel=accel))
