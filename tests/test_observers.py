"""Super-twisting observer, eq. (dob) of the paper: the system against the
equations written out here, and convergence on a known constant disturbance."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from wslip_drake.control.observers import SuperTwistingGains, SuperTwistingObserver


def dob_step(xi, z, y, f, k1, k2, h):
    """Eq. (dob), forward Euler at period h, written out independently:
    D = -k1 sqrt|xi - y| sigma(xi - y) - k2 int sigma(xi - y) dt,
    xi' = f + D, with z the integral of sigma; returns (xi+, z+, D)."""
    xi, z, y, f = (np.asarray(v, dtype=float) for v in (xi, z, y, f))
    sigma = np.sign(xi - y)
    D = -k1 * np.sqrt(np.abs(xi - y)) * sigma - k2 * z
    return xi + h * (f + D), z + h * sigma, D


def _observed_integrator(d, f, gains):
    """A plant y' = f + d (an Integrator from y = 0) observed with model rate f:
    (its Simulator, the observer)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    builder = DiagramBuilder()
    plant = builder.AddSystem(Integrator(len(d)))
    builder.Connect(builder.AddSystem(ConstantVectorSource(f + d)).get_output_port(),
                    plant.get_input_port())
    obs = builder.AddSystem(SuperTwistingObserver(len(d), gains))
    builder.Connect(plant.get_output_port(), obs.get_measured_input_port())
    builder.Connect(builder.AddSystem(ConstantVectorSource(f)).get_output_port(),
                    obs.get_model_rate_input_port())
    builder.Connect(builder.AddSystem(ConstantVectorSource([0.0])).get_output_port(),
                    obs.get_freeze_input_port())
    return Simulator(builder.Build()), obs


def _run_offline(d, f_of_t, gains, t_end=3.0):
    """Exact plant y' = f + d integrated in closed form, observer stepped at h."""
    h = gains.period
    n = len(d)
    xi, z = np.zeros(n), np.zeros(n)
    y = np.zeros(n)
    Ds = []
    for k in range(int(t_end / h)):
        t = k * h
        f = f_of_t(t)
        xi, z, D = dob_step(xi, z, y, f, gains.k1, gains.k2, h)
        Ds.append(D)
        y = y + h * (f + d)  # exact for f, d constant over the step
    return np.array(Ds)


def test_the_written_out_observer_converges_to_a_constant_disturbance():
    """The equations themselves (the reference of the tests below) estimate d."""
    gains = SuperTwistingGains(k1=15.0, k2=150.0, period=0.002)
    d = np.array([3.0, -1.5])
    Ds = _run_offline(d, lambda t: np.array([np.sin(t), 0.5]), gains)
    np.testing.assert_allclose(Ds[-500:].mean(axis=0), d, atol=0.05)


def test_leaf_system_in_closed_loop_matches_the_equations_tick_by_tick():
    """The observer system on a plant y' = f + d, sampled at its ticks, against
    dob_step run on the same measurements."""
    gains = SuperTwistingGains(k1=8.0, k2=100.0, period=0.002)
    d, f = np.array([2.0, -1.0]), np.array([-0.5, 0.3])
    sim, obs = _observed_integrator(d, f, gains)
    obs_context = obs.GetMyContextFromRoot(sim.get_context())
    h = gains.period
    xi, z = None, np.zeros(2)
    for k in range(200):
        y = (f + d) * k * h  # the integrator's state at the tick t_k (from 0)
        if xi is None:
            xi_next, D = y.copy(), np.zeros(2)  # the first tick initialises xi = y
        else:
            xi_next, z, D = dob_step(xi, z, y, f, gains.k1, gains.k2, h)
        sim.AdvanceTo(k * h + 1e-4)
        np.testing.assert_allclose(obs.get_disturbance_output_port().Eval(obs_context), D,
                                   atol=1e-9)
        xi = xi_next




@pytest.mark.parametrize("n", [2, 4])  # (4: the size of the robot's two observers)
def test_leaf_system_matches_offline_steps_and_freezes(n):
    gains = SuperTwistingGains(k1=10.0, k2=100.0, period=0.002)
    obs = SuperTwistingObserver(n, gains)
    context = obs.CreateDefaultContext()
    y = np.array([0.2, -0.1, 0.3, 0.05])[:n]
    f = np.array([1.0, 0.0, -0.5, 2.0])[:n]
    obs.get_measured_input_port().FixValue(context, y)
    obs.get_model_rate_input_port().FixValue(context, f)
    obs.get_freeze_input_port().FixValue(context, [0.0])
    sim = Simulator(obs, context)
    sim.AdvanceTo(0.0)  # the t = 0 tick initialises xi = y, z = 0
    np.testing.assert_allclose(obs.get_state_estimate_output_port().Eval(context), y)
    sim.AdvanceTo(0.0021)  # one more tick: xi = y + h (f + 0), D = 0 (s = 0)
    xi_ref, z_ref, D_ref = dob_step(y, np.zeros(n), y, f, gains.k1, gains.k2,
                                               gains.period)
    np.testing.assert_allclose(obs.get_state_estimate_output_port().Eval(context), xi_ref)
    sim.AdvanceTo(0.0041)  # s = h f now: a nonzero estimate
    _, _, D2 = dob_step(xi_ref, z_ref, y, f, gains.k1, gains.k2, gains.period)
    D_now = obs.get_disturbance_output_port().Eval(context)
    np.testing.assert_allclose(D_now, D2)
    assert np.linalg.norm(D_now) > 0
    # Freeze: the estimate is held.
    obs.get_freeze_input_port().FixValue(context, [1.0])
    sim.AdvanceTo(0.05)
    np.testing.assert_allclose(obs.get_disturbance_output_port().Eval(context), D_now)
    # Unfreeze: restart from the measurement with a zero estimate.
    y2 = np.array([1.0, 2.0, -1.0, 0.5])[:n]
    obs.get_measured_input_port().FixValue(context, y2)
    obs.get_freeze_input_port().FixValue(context, [0.0])
    sim.AdvanceTo(0.0509)  # the pending 0.05 tick runs unfrozen: a restart
    np.testing.assert_allclose(obs.get_state_estimate_output_port().Eval(context), y2)
    np.testing.assert_allclose(obs.get_disturbance_output_port().Eval(context), 0.0)


@pytest.mark.parametrize("k2", [50.0, 300.0])
def test_leaf_system_estimates_disturbance_in_closed_loop(k2):
    """The system estimates d when y really follows y' = f + d (plant simulated)."""
    d, f = np.array([2.0]), np.array([-0.5])
    sim, obs = _observed_integrator(d, f, SuperTwistingGains(k1=8.0, k2=k2))
    sim.AdvanceTo(2.0)
    D = obs.get_disturbance_output_port().Eval(obs.GetMyContextFromRoot(sim.get_context()))
    np.testing.assert_allclose(D, d, atol=3 * k2 * 0.002)
