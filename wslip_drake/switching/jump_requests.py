"""Scripted jump requests: the phase switcher's ``jump_request`` input from a list.

Each :class:`JumpRequest` fires once, at a time or when the sensed wheel
point first reaches a world x (a jump placed before a terrain edge: the
distance, not the clock, decides where the robot takes off). Requests fire in
order; one fires only after the one before it.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem


@dataclass(frozen=True)
class JumpRequest:
    """One jump on command."""

    # Fire at this time [s] (NaN: use at_x).
    at_time: float = math.nan
    # Fire when the sensed wheel point reaches this world x [m] (NaN: use at_time).
    at_x: float = math.nan
    # Apex [m] above the take-off ground (NaN: the jump's planned apex).
    apex: float = math.nan

    def due(self, t: float, x: float) -> bool:
        if math.isfinite(self.at_time):
            return t >= self.at_time - 1e-9
        return x >= self.at_x


class JumpRequestSchedule(LeafSystem):
    """Sends :class:`JumpRequest` s to a switcher's ``jump_request`` input.

    .. pydrake_system::

        name: JumpRequestSchedule
        input_ports:
        - wslip_state
        output_ports:
        - jump_request

    ``wslip_state`` (8): the sensed W-SLIP state (its x decides ``at_x``
    requests). ``jump_request`` (2): (requests fired so far, apex of the
    latest, NaN: planned). The count of fired requests is discrete state,
    latched by a periodic event at ``period``; the output also counts the
    next request once it is due, so a switcher ticking at the same instant
    sees it at once.
    """

    def __init__(self, requests, period: float = 0.002):
        super().__init__()
        self._requests = tuple(requests)
        self._wslip_state = self.DeclareVectorInputPort("wslip_state", 8)
        self._count = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._output = self.DeclareVectorOutputPort(
            "jump_request", BasicVector(2), self._calc_request,
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(),
                                   self._wslip_state.ticket()})

    @property
    def requests(self) -> tuple[JumpRequest, ...]:
        return self._requests

    def get_wslip_state_input_port(self):
        return self._wslip_state

    def get_jump_request_output_port(self):
        return self._output

    def _fired(self, context) -> int:
        """Requests fired so far: the latched ones, and the next if it is due now."""
        n = int(context.get_discrete_state(self._count).GetAtIndex(0))
        if n >= len(self._requests):
            return n
        request = self._requests[n]
        x = float(self._wslip_state.Eval(context)[0]) if math.isnan(request.at_time) else math.nan
        return n + 1 if request.due(context.get_time(), x) else n

    def _update(self, context, discrete_state):
        n = self._fired(context)
        if n == int(context.get_discrete_state(self._count).GetAtIndex(0)):
            return EventStatus.DidNothing()
        discrete_state.get_mutable_vector(self._count).SetAtIndex(0, n)
        return EventStatus.Succeeded()

    def _calc_request(self, context, output):
        n = self._fired(context)
        apex = self._requests[n - 1].apex if n > 0 else math.nan
        output.SetFromVector(np.array([n, apex]))
