"""The mode supervisor: turns the closest operator's zone into the robot's speed scale."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from barrierless.zone_names import Zone

_KNOWN_ZONES = {float(z) for z in Zone}
# Layout of the supervisor's discrete state.
_SCALE, _STOP, _STOP_COUNT = 0, 1, 2


def static_mode_speed_scale(zone: int, *, green: float, yellow: float) -> float:
    """The static SSM table: green -> `green`, yellow -> `yellow`, red -> 0 (category-2 stop).

    An empty cell (Zone.NONE) runs at the green speed.
    """
    if zone == Zone.RED:
        return 0.0
    if zone == Zone.YELLOW:
        return float(yellow)
    return float(green)


class ModeSupervisor(LeafSystem):
    """Static SSM mode: the closest operator's zone selects the speed scale.

    Green 100 %, yellow 50 % (configurable), red: a category-2 protective stop (speed scale 0:
    the trajectory source decelerates along its path and holds position, powered), released as
    soon as the closest operator has left the red zone. The supervisor samples its input every
    ``update_period`` (the controller cycle); its state (scale, stop latch, number of stops) lives
    in the Context.

    .. pydrake_system::
        name: ModeSupervisor
        input_ports:
        - closest
        output_ports:
        - speed_scale
        - protective_stop
        - stop_count

    ``closest`` is the ZoneClassifier's [distance, zone, index] of the closest operator. A zone
    value that is no Zone (NaN, out of range) is taken as red: a broken input stops the arm.
    """

    def __init__(
        self, *, update_period: float, green_scale: float = 1.0, yellow_scale: float = 0.5
    ):
        super().__init__()
        if not update_period > 0:
            raise ValueError(f"update_period={update_period!r} must be > 0")
        for name, value in (("green_scale", green_scale), ("yellow_scale", yellow_scale)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name}={value!r} must be in [0, 1]")
        self._green = float(green_scale)
        self._yellow = float(yellow_scale)
        self._closest_port = self.DeclareVectorInputPort("closest", 3)
        self._state_index = self.DeclareDiscreteState(np.array([self._green, 0.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._Update)
        ticket = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "speed_scale", BasicVector(1), self._CalcScale, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "protective_stop", BasicVector(1), self._CalcStop, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "stop_count", BasicVector(1), self._CalcStopCount, prerequisites_of_calc=ticket
        )

    def _Update(self, context, discrete_state):
        value = float(self._closest_port.Eval(context)[1])
        # A zone that is not one (NaN, out of range) comes from a broken upstream: stop.
        zone = int(value) if value in _KNOWN_ZONES else int(Zone.RED)
        old = context.get_discrete_state(self._state_index).value()
        scale = static_mode_speed_scale(zone, green=self._green, yellow=self._yellow)
        stop = 1.0 if zone == Zone.RED else 0.0
        count = old[_STOP_COUNT] + (1.0 if stop and not old[_STOP] else 0.0)
        discrete_state.set_value(self._state_index, [scale, stop, count])

    def _value(self, context, k: int) -> float:
        return context.get_discrete_state(self._state_index).value()[k]

    def _CalcScale(self, context, output):
        output.SetAtIndex(0, self._value(context, _SCALE))

    def _CalcStop(self, context, output):
        output.SetAtIndex(0, self._value(context, _STOP))

    def _CalcStopCount(self, context, output):
        output.SetAtIndex(0, self._value(context, _STOP_COUNT))
