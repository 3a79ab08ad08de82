"""The shared RK4 against closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloco import integrators, vhip


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def test_rk4_step_is_fourth_order_on_exponential_growth():
    # x' = x: one step gives the Taylor polynomial of e^h to fourth order exactly.
    h = 0.1
    x = integrators.rk4_step(lambda y: y, jnp.float64(1.0), h)
    assert float(x) == pytest.approx(1 + h + h**2 / 2 + h**3 / 6 + h**4 / 24, rel=1e-15)


def test_rk4_on_a_pytree_matches_the_harmonic_oscillator():
    def f(s):
        return {"q": s["p"], "p": -s["q"]}

    s = integrators.rk4(f, {"q": jnp.float64(1.0), "p": jnp.float64(0.0)}, 1e-3, 2000)
    np.testing.assert_allclose([s["q"], s["p"]], [np.cos(2.0), -np.sin(2.0)], atol=1e-11)


def test_rk4_rejects_zero_steps():
    with pytest.raises(ValueError, match="n_steps"):
        integrators.rk4(lambda y: y, 1.0, 0.1, 0)


def test_vhip_held_input_step_matches_the_ballistic_closed_form():
    # u = 0: free fall of the CoM, c(t) = c0 + v0 t - g/2 t^2 vertically.
    x0 = jnp.array([0.1, 1.0, 0.3, 0.2])
    x = vhip.held_input_step(x0, jnp.float64(0.0), 0.05, 9.81, 5)
    t = 0.05
    expected = [0.1 + 0.3 * t, 1.0 + 0.2 * t - 9.81 / 2 * t**2, 0.3, 0.2 - 9.81 * t]
    np.testing.assert_allclose(x, expected, atol=1e-12)
