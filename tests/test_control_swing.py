"""Tests for jaxloco.control.swing: boundary conditions (position, velocity, apex) of the
swing-foot trajectory of 3.4.2, derivatives against central differences, the phase quintic
against a NumPy solve of its six conditions, slerp's end points and angular velocity.
Float64 throughout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly

from jaxloco.control import swing

_TOL = 1e-9
_TOL_FD = 1e-6  # central differences, h = 1e-5 s
_H = 1e-5


@pytest.fixture(scope="module", autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def _quat_yaw(y):
    return np.array([np.cos(y / 2), 0.0, 0.0, np.sin(y / 2)])


def _traj(dz=0.0, yaw_f=0.3):
    return swing.swing_trajectory(
        2.0,
        0.75,
        jnp.array([0.0, 0.11, 0.08]),
        jnp.array(_quat_yaw(0.0)),
        jnp.array([0.8, 0.15, 0.08 + dz]),
        jnp.array(_quat_yaw(yaw_f)),
    )


@pytest.mark.parametrize("dz", [0.0, 0.05, -0.05])
def test_boundary_conditions(dz):
    tr = _traj(dz)
    ev = jax.jit(swing.evaluate)
    start, end = ev(tr, 2.0), ev(tr, 2.75)
    np.testing.assert_allclose(start.position, tr.p0, atol=_TOL)
    np.testing.assert_allclose(start.velocity, 0.0, atol=_TOL)
    np.testing.assert_allclose(start.acceleration, 0.0, atol=_TOL)
    np.testing.assert_allclose(end.position, tr.pf, atol=_TOL)
    np.testing.assert_allclose(end.velocity, [0.0, 0.0, swing.TOUCHDOWN_VELOCITY], atol=_TOL)
    # Touchdown rate ds/dt = zd_f / (dz/ds)(1), dz/ds(1) = 3 dz_f - 4 (max(0, dz_f) + apex);
    # the horizontal cubic then decelerates at h''(1) (ds/dt)^2 = -6 (ds/dt)^2.
    rate = swing.TOUCHDOWN_VELOCITY / (3 * dz - 4 * (max(0.0, dz) + swing.APEX_HEIGHT))
    dxy = np.asarray(tr.pf[:2] - tr.p0[:2])
    np.testing.assert_allclose(end.acceleration[:2], -6 * rate**2 * dxy, atol=_TOL)
    np.testing.assert_allclose(end.quaternion, tr.qf, atol=_TOL)
    np.testing.assert_allclose(end.angular_velocity, 0.0, atol=_TOL)
    # Apex: at the time where the phase is 1/2 (bisection on the horizontal progress).
    lo, hi = 2.0, 2.75
    frac = lambda t: float((ev(tr, t).position[0] - tr.p0[0]) / (tr.pf[0] - tr.p0[0]))  # noqa: E731
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if frac(mid) < 0.5 else (lo, mid)
    z_mid = float(ev(tr, lo).position[2])
    np.testing.assert_allclose(z_mid - 0.08, max(0.0, dz) + swing.APEX_HEIGHT, atol=1e-7)


def test_flat_swing_peaks_at_apex():
    tr = _traj(0.0)
    ts = jnp.linspace(2.0, 2.75, 2001)
    z = jax.vmap(swing.evaluate, in_axes=(None, 0))(tr, ts).position[:, 2]
    np.testing.assert_allclose(float(jnp.max(z)) - 0.08, swing.APEX_HEIGHT, atol=1e-6)
    assert float(jnp.min(z)) >= 0.08 - _TOL


@pytest.mark.parametrize("dz", [0.0, 0.04])
def test_derivatives_against_central_differences(dz):
    tr = _traj(dz, yaw_f=0.7)
    ev = jax.jit(swing.evaluate)
    for t in np.linspace(2.01, 2.74, 9):
        a, b, m = ev(tr, t - _H), ev(tr, t + _H), ev(tr, t)
        np.testing.assert_allclose(m.velocity, (b.position - a.position) / (2 * _H), atol=_TOL_FD)
        np.testing.assert_allclose(
            m.acceleration, (b.velocity - a.velocity) / (2 * _H), atol=_TOL_FD
        )
        # World angular velocity from the quaternion rate: omega = 2 vec(qdot q*).
        qd = (np.asarray(b.quaternion) - np.asarray(a.quaternion)) / (2 * _H)
        q = np.asarray(m.quaternion)
        qc = q * [1, -1, -1, -1]
        w = 2 * np.asarray(swing._quat_mul(jnp.array(qd), jnp.array(qc)))[1:]
        np.testing.assert_allclose(m.angular_velocity, w, atol=_TOL_FD)
        np.testing.assert_allclose(
            m.angular_acceleration,
            (b.angular_velocity - a.angular_velocity) / (2 * _H),
            atol=_TOL_FD,
        )


@pytest.mark.parametrize("v", [0.0, 0.1875, 0.6])
def test_phase_quintic_against_numpy_solve(v):
    # Rows: s(0), s'(0), s''(0), s(1), s'(1), s''(1) of c0 + c1 t + ... + c5 t^5.
    M = np.zeros((6, 6))
    for k in range(6):
        M[0, k] = 1.0 if k == 0 else 0.0
        M[1, k] = 1.0 if k == 1 else 0.0
        M[2, k] = 2.0 if k == 2 else 0.0
        M[3, k] = 1.0
        M[4, k] = k
        M[5, k] = k * (k - 1)
    c = np.linalg.solve(M, [0, 0, 0, 1, v, 0])
    tau = np.linspace(0, 1, 11)
    s, sd, sdd = swing.phase_quintic(jnp.array(tau), v)
    np.testing.assert_allclose(s, npoly.polyval(tau, c), atol=_TOL)
    np.testing.assert_allclose(sd, npoly.polyval(tau, npoly.polyder(c)), atol=_TOL)
    np.testing.assert_allclose(sdd, npoly.polyval(tau, npoly.polyder(c, 2)), atol=_TOL)


def test_slerp_shorter_arc_and_identity():
    q0 = jnp.array(_quat_yaw(0.2))
    q, r = swing.slerp(q0, -jnp.array(_quat_yaw(0.5)), 0.5)  # same rotation, other sign
    np.testing.assert_allclose(np.abs(q @ _quat_yaw(0.35)), 1.0, atol=_TOL)
    np.testing.assert_allclose(r, [0, 0, 0.3], atol=_TOL)
    q, r = swing.slerp(q0, q0, 0.7)
    np.testing.assert_allclose(q, q0, atol=_TOL)
    np.testing.assert_allclose(r, 0.0, atol=_TOL)
    assert np.all(np.isfinite(jax.grad(lambda s: swing.slerp(q0, q0, s)[0][0])(0.3)))


def test_orientation_reference_held_outside():
    q0, qf = jnp.array(_quat_yaw(0.0)), jnp.array(_quat_yaw(1.0))
    for t, want in ((0.5, q0), (3.5, qf)):
        q, w, wd = swing.orientation_reference(q0, qf, 1.0, 2.0, t)
        np.testing.assert_allclose(q, want, atol=_TOL)
        np.testing.assert_allclose(w, 0.0, atol=_TOL)
        np.testing.assert_allclose(wd, 0.0, atol=_TOL)


def test_vmaps_over_trajectories():
    trs = jax.vmap(lambda dz: _traj(dz))(jnp.array([0.0, 0.05]))
    out = jax.jit(jax.vmap(swing.evaluate, in_axes=(0, None)))(trs, 2.75)
    np.testing.assert_allclose(out.position[:, 2], [0.08, 0.13], atol=_TOL)


@pytest.mark.parametrize(
    "kw", [dict(duration=0.0), dict(apex=-0.1), dict(t0=float("nan")), dict(p0=jnp.zeros(2))]
)
def test_bad_arguments(kw):
    args = dict(
        t0=0.0,
        duration=0.75,
        p0=jnp.zeros(3),
        q0=jnp.array(_quat_yaw(0)),
        pf=jnp.ones(3),
        qf=jnp.array(_quat_yaw(0)),
    )
    args.update(kw)
    with pytest.raises(ValueError):
        swing.swing_trajectory(**args)
