"""Super-twisting disturbance observers, eq. (dob) of the paper.

One observer estimates a vector disturbance ``D`` acting on a model

    d/dt y = f + D,

where ``y`` is measured and ``f`` is the nominal model's rate (for the
T-WIP observer f = A_c e_c + B_c dtau_w, for the upper-body observer
f = H_c^-1 (tau_c - G_c)). The observer state is (xi, z) per component:

    s   = xi - y
    D   = -k1 sqrt|s| sign(s) - k2 z                 (z is the integral of sign(s))
    xi+ = xi + h (f + D)
    z+  = z + h sign(s)

discretised with the observer period h (forward Euler, 500 Hz; the step
is compiled with numba, :mod:`wslip_drake.compiled`). Under a
constant disturbance D converges to it (D_w -> B_c d_w, D_c -> -H_c^-1 d_c).

The observer freezes (state and estimate held) while its ``freeze`` input is
nonzero (flight) and restarts from xi = y, z = 0 (zero estimate) when the
freeze ends (touchdown).

Safe mode and guards: while the optional ``reset``
input is nonzero (the phase switcher's safe balance mode) the estimate is
zero and the observer is held uninitialised, so it would restart from the
measurement when ``reset`` falls. A tick whose ``measured`` or
``model_rate`` is not finite is skipped (state and estimate held), so a NaN
measurement never enters xi or z.
"""


import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from wslip_drake.compiled import BOOL, FLOAT, OUT_VECTOR, VECTOR
from wslip_drake.config_loader import bounded


@dataclass
class SuperTwistingGains:
    """Gains of one super-twisting observer (paper: K1, K2 or K3, K4)."""

    # Proportional-to-sqrt gain k1 (K1 or K3).
    k1: float = bounded(20.0, 0.0, None, lo_open=True)
    # Integral gain k2 (K2 or K4); the steady estimate is -k2 z.
    k2: float = bounded(400.0, 0.0, None, lo_open=True)
    # Observer period h [s]; the paper runs its observers at 500 Hz.
    period: float = bounded(0.002, 0.0, 0.1, lo_open=True)


def _finite(v) -> bool:
    """All entries finite (a finite sum has only finite terms: one cheap test
    per tick; the elementwise one only when the sum is not finite)."""
    return math.isfinite(v.sum()) or bool(np.isfinite(v).all())


@njit(cache=True)
def _step(xi, z, y, f, k1, k2, h, out):
    """(xi+, z+, D) of eq. (dob) into out[:3 n]."""
    n = xi.shape[0]
    for i in range(n):
        s = xi[i] - y[i]
        sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)
        D_i = -k1 * math.sqrt(abs(s)) * sgn - k2 * z[i]
        out[i] = xi[i] + h * (f[i] + D_i)
        out[n + i] = z[i] + h * sgn
        out[2 * n + i] = D_i


@njit(BOOL(VECTOR, VECTOR, VECTOR, FLOAT, FLOAT, FLOAT, OUT_VECTOR), cache=True)
def _observer_step_kernel(x, y, f, k1, k2, h, out):
    """The observer's running tick: from its state group x = [xi, z,
    initialised, frozen] and finite y, f, the new group (2 n + 2) and D (n)
    into out; returns False (out unset) if y or f has a non-finite entry.
    Compiled (numba)."""
    n = y.shape[0]
    for i in range(n):
        if not (math.isfinite(y[i]) and math.isfinite(f[i])):
            return False
    step = np.empty(3 * n)  # (xi+, z+, D)
    _step(x[:n], x[n:2 * n], y, f, k1, k2, h, step)
    for i in range(2 * n):
        out[i] = step[i]
    out[2 * n], out[2 * n + 1] = x[2 * n], x[2 * n + 1]
    for i in range(n):
        out[2 * n + 2 + i] = step[2 * n + i]
    return True


class SuperTwistingObserver(LeafSystem):
    """A super-twisting disturbance observer with its state in discrete state.

    .. pydrake_system::

        name: SuperTwistingObserver
        input_ports:
        - measured
        - model_rate
        - freeze
        - reset (optional)
        output_ports:
        - disturbance
        - state_estimate

    ``measured`` is y (n), ``model_rate`` is f (n), ``freeze`` is a scalar:
    nonzero holds the observer (flight); its falling edge (touchdown)
    re-initialises xi to the measurement and z to zero. ``disturbance`` is D
    from the latest update and ``state_estimate`` is xi; both depend only on
    the discrete state, so the observer can sit in a feedback loop with the
    controller that consumes D without an algebraic loop.
    """

    def __init__(self, size: int, gains: SuperTwistingGains):
        super().__init__()
        self._n = size
        self._gains = gains
        self._measured = self.DeclareVectorInputPort("measured", size)
        self._model_rate = self.DeclareVectorInputPort("model_rate", size)
        self._freeze = self.DeclareVectorInputPort("freeze", 1)
        self._reset = self.DeclareVectorInputPort("reset", 1)
        # Discrete state, two groups: [xi (n), z (n), initialised, frozen],
        # and the estimate D (n), the ``disturbance`` output as a state
        # output port (read every tick: no Python call).
        self._state = self.DeclareDiscreteState(2 * size + 2)
        self._D = self.DeclareDiscreteState(size)
        self.DeclarePeriodicDiscreteUpdateEvent(gains.period, 0.0, self._update)
        self._disturbance = self.DeclareStateOutputPort("disturbance", self._D)
        self._estimate = self.DeclareVectorOutputPort(
            "state_estimate", BasicVector(size), self._calc_estimate,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)})

    def get_measured_input_port(self):
        return self._measured

    def get_model_rate_input_port(self):
        return self._model_rate

    def get_freeze_input_port(self):
        return self._freeze

    def get_reset_input_port(self):
        return self._reset

    def get_disturbance_output_port(self):
        return self._disturbance

    def get_state_estimate_output_port(self):
        return self._estimate

    def _update(self, context, discrete_state):
        # (A discrete update starts from the current values: a group that is
        # not written is held.)
        n = self._n
        x = context.get_discrete_state(self._state).get_value()
        initialised, was_frozen = x[2 * n] > 0.5, x[2 * n + 1] > 0.5
        if self._reset.HasValue(context) and self._reset.Eval(context)[0] != 0.0:
            # Zero estimate, uninitialised: restarts when reset falls.
            discrete_state.set_value(self._state, np.zeros(2 * n + 2))
            discrete_state.set_value(self._D, np.zeros(n))
            return EventStatus.Succeeded()
        y = self._measured.Eval(context)
        frozen = self._freeze.HasValue(context) and self._freeze.Eval(context)[0] != 0.0
        running = initialised and not was_frozen and not frozen
        if not running and not _finite(y):  # (the running tick's kernel checks y itself)
            return EventStatus.DidNothing()  # hold: a NaN never enters xi, z
        if frozen:
            new = x.copy()
            new[2 * n + 1] = 1.0  # state and estimate held
        elif not initialised or was_frozen:
            # First tick, or touchdown after a flight: restart from the measurement.
            new = np.zeros(2 * n + 2)
            new[:n], new[2 * n] = y, 1.0
            discrete_state.set_value(self._D, np.zeros(n))
        else:
            g = self._gains
            out = np.empty(3 * n + 2)  # [xi+, z+, flags, D]
            if not _observer_step_kernel(x, y, self._model_rate.Eval(context), g.k1, g.k2,
                                         g.period, out):
                return EventStatus.DidNothing()  # (a non-finite y or f)
            new = out[:2 * n + 2]
            discrete_state.set_value(self._D, out[2 * n + 2:])
        discrete_state.set_value(self._state, new)
        return EventStatus.Succeeded()

    def _calc_estimate(self, context, output):
        x = context.get_discrete_state(self._state).get_value()
        output.SetFromVector(x[:self._n])
