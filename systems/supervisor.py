"""The mode supervisor: turns the zones (and, in the dynamic modes, link clearance) into speed."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.zone_names import Zone

_KNOWN_ZONES = {float(z) for z in Zone}
# Layout of the supervisor's discrete state.
_SCALE, _STOP, _STOP_COUNT, _CLEAR_TIME, _RESTARTS, _CHATTER, _LAST_RESTART = range(7)


def static_mode_speed_scale(zone: int, *, green: float, yellow: float) -> float:
    """The static SSM table: green -> `green`, yellow -> `yellow`, red -> 0 (category-2 stop).

    An empty cell (Zone.NONE) runs at the green speed.
    """
    if zone == Zone.RED:
        return 0.0
    if zone == Zone.YELLOW:
        return float(yellow)
    return float(green)


class ModeSupervisor(WitnessFreeLeafSystem):
    """The speed table of a mode, a category-2 stop on its causes, and the restart rule.

    The closest operator's zone selects the speed scale (green, yellow, red; an empty cell runs
    green). A stop is caused by the red zone (``stop_in_red``: the static mode) and/or by a
    negative link clearance (``use_clearance``: the dynamic modes, see
    :class:`~barrierless.systems.link_clearance.LinkClearanceMonitor`) and/or by a request on
    ``stop_request`` (``use_stop_request``: the avoidance mode's replanner, see
    :class:`~barrierless.systems.avoidance_replanner.AvoidanceReplanner`). While stopped the speed
    scale is 0: the trajectory source decelerates along its path and holds position, powered. The
    stop is released once its cause has been gone for ``restart_delay`` (hysteresis against
    chatter at a boundary; 0 releases at the first cycle without a cause, the paper's rule). A
    stop that begins within ``chatter_window`` of the last restart counts as chatter.

    The supervisor samples its inputs every ``update_period`` (the controller cycle); its state
    (scale, stop latch, counts, timers) lives in the Context. A zone value that is no Zone (NaN,
    out of range) and a NaN clearance are taken as causes to stop: a broken input stops the arm.

    .. pydrake_system::
        name: ModeSupervisor
        input_ports:
        - closest
        - clearance (use_clearance only)
        - stop_request (use_stop_request only)
        output_ports:
        - speed_scale
        - protective_stop
        - stop_count
        - restart_count
        - chatter_count

    ``closest`` is the ZoneClassifier's [distance, zone, index] of the closest operator;
    ``clearance`` the LinkClearanceMonitor's output (its first entry, the margin, is read);
    ``stop_request`` a 0/1 flag (anything but 0, NaN included, is a cause).
    """

    def __init__(
        self,
        *,
        update_period: float,
        green_scale: float = 1.0,
        yellow_scale: float = 0.5,
        red_scale: float = 0.0,
        stop_in_red: bool = True,
        use_clearance: bool = False,
        use_stop_request: bool = False,
        restart_delay: float = 0.0,
        chatter_window: float = 1.0,
    ):
        super().__init__()
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        for name, value in (
            ("green_scale", green_scale),
            ("yellow_scale", yellow_scale),
            ("red_scale", red_scale),
        ):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value!r} must be in [0, 1]")
        for name, value in (("restart_delay", restart_delay), ("chatter_window", chatter_window)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}={value!r} must be finite and >= 0")
        if not (stop_in_red or use_clearance or use_stop_request):
            raise ValueError(
                "a mode must stop on something: stop_in_red, use_clearance or use_stop_request"
            )
        self._period = float(update_period)
        self._scales = {
            int(Zone.GREEN): float(green_scale),
            int(Zone.YELLOW): float(yellow_scale),
            int(Zone.RED): float(red_scale),
            int(Zone.NONE): float(green_scale),
        }
        self._stop_in_red = bool(stop_in_red)
        self._restart_delay = float(restart_delay)
        self._chatter_window = float(chatter_window)
        self._closest_port = self.DeclareVectorInputPort("closest", 3)
        self._clearance_port = (
            self.DeclareVectorInputPort("clearance", 5) if use_clearance else None
        )
        self._request_port = (
            self.DeclareVectorInputPort("stop_request", 1) if use_stop_request else None
        )
        initial = np.array([green_scale, 0.0, 0.0, 0.0, 0.0, 0.0, -np.inf])
        self._state_index = self.DeclareDiscreteState(initial)
        # The speed scale and the stop flag, which every step reads, also as groups of their own
        # (written with the state, the same values): state output ports, copied by Drake with
        # no Python callback.
        self._scale_index = self.DeclareDiscreteState(initial[_SCALE : _SCALE + 1])
        self._stop_index = self.DeclareDiscreteState(initial[_STOP : _STOP + 1])
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._Update)
        self.DeclareStateOutputPort("speed_scale", self._scale_index)
        self.DeclareStateOutputPort("protective_stop", self._stop_index)
        ticket = {self.xd_ticket()}
        for name, k in (
            ("stop_count", _STOP_COUNT),
            ("restart_count", _RESTARTS),
            ("chatter_count", _CHATTER),
        ):
            self.DeclareVectorOutputPort(
                name,
                BasicVector(1),
                lambda context, output, k=k: output.SetAtIndex(0, self._value(context, k)),
                prerequisites_of_calc=ticket,
            )

    def _Update(self, context, discrete_state):
        value = float(self._closest_port.Eval(context)[1])
        # A zone that is not one (NaN, out of range) comes from a broken upstream: stop.
        zone = int(value) if value in _KNOWN_ZONES else None
        cause = zone is None or (self._stop_in_red and zone == Zone.RED)
        if self._clearance_port is not None:
            margin = float(self._clearance_port.Eval(context)[0])
            cause = cause or not (margin >= 0.0)  # NaN is a cause too
        if self._request_port is not None:
            cause = cause or float(self._request_port.Eval(context)[0]) != 0.0
        # Python floats (seven values: numpy's per-element cost is many times the arithmetic).
        x = context.get_discrete_state(self._state_index).value().tolist()
        t = context.get_time()
        if cause:
            if not x[_STOP]:
                x[_STOP_COUNT] += 1
                if t - x[_LAST_RESTART] < self._chatter_window:
                    x[_CHATTER] += 1
            x[_STOP], x[_CLEAR_TIME] = 1.0, 0.0
        elif x[_STOP]:
            x[_CLEAR_TIME] += self._period
            if x[_CLEAR_TIME] >= self._restart_delay - 1e-9:
                x[_STOP], x[_CLEAR_TIME] = 0.0, 0.0
                x[_RESTARTS] += 1
                x[_LAST_RESTART] = t
        x[_SCALE] = 0.0 if x[_STOP] else self._scales[int(Zone.RED) if zone is None else zone]
        # Written through the groups' numpy views (a third cheaper than set_value of new arrays).
        discrete_state.get_mutable_value(self._state_index)[:] = x
        discrete_state.get_mutable_value(self._scale_index)[0] = x[_SCALE]
        discrete_state.get_mutable_value(self._stop_index)[0] = x[_STOP]

    def _value(self, context, k: int) -> float:
        return context.get_discrete_state(self._state_index).GetAtIndex(k)
