"""The controller protocol: lifting laws, jit and hashing."""

import jax
import jax.numpy as jnp
import pytest

from jaxloco import protocol


def _law(params, obs):
    return params * obs


def test_stateless_lifts_a_law_into_init_and_step():
    c = protocol.stateless(_law)
    assert c.init(2.0, jnp.ones(3)) == ()
    cstate, command, info = c.step(2.0, (), jnp.arange(3.0))
    assert cstate == () and info == {}
    assert jnp.array_equal(command, jnp.array([0.0, 2.0, 4.0]))


def test_stateless_controller_functions_jit():
    c = protocol.stateless(_law)
    _, command, _ = jax.jit(c.step)(3.0, (), jnp.ones(2))
    assert jnp.array_equal(command, jnp.full(2, 3.0))
    assert jax.jit(c.init)(3.0, jnp.ones(2)) == ()


def test_equal_laws_give_equal_hashable_controllers():
    a, b = protocol.stateless(_law), protocol.stateless(_law)
    assert a == b and hash(a) == hash(b)
    assert protocol.stateless(abs) != a


def test_as_controller_accepts_protocol_objects_and_laws():
    c = protocol.stateless(_law)
    assert protocol.as_controller(c) is c
    lifted = protocol.as_controller(_law)
    assert isinstance(lifted, protocol.ControllerLike)
    assert lifted.step(1.0, (), 5.0)[1] == 5.0


def test_bad_controllers_are_rejected():
    with pytest.raises(TypeError, match="law must be callable"):
        protocol.stateless(3)
    with pytest.raises(TypeError, match="init"):
        protocol.as_controller(object())
