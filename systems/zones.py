"""Safety zones: classify each operator by its horizontal distance from the robot base."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from barrierless.systems.operators import STATE_SIZE
from barrierless.zone_names import Zone, classify_distances

ZONE_COLORS_RGBA: dict[Zone, tuple[float, float, float, float]] = {
    Zone.GREEN: (0.1, 0.7, 0.2, 1.0),
    Zone.YELLOW: (0.95, 0.8, 0.1, 1.0),
    Zone.RED: (0.85, 0.1, 0.1, 1.0),
}

# Distance reported for an empty slot and for "nobody in the cell".
NO_OPERATOR_DISTANCE = np.inf


class ZoneClassifier(LeafSystem):
    """Classifies every operator into the red, yellow or green zone and finds the closest one.

    The distance is horizontal, from the robot base axis to the operator's head centre (the
    position the perception chain measures), as in the paper. The boundaries S_a and S_b come from
    :func:`barrierless.ssm.compute_ssm`.

    .. pydrake_system::
        name: ZoneClassifier
        input_ports:
        - operator_states
        output_ports:
        - zones
        - distances
        - closest

    ``operator_states``: STATE_SIZE values per slot (x, y, height, present). ``zones``: a Zone
    per slot. ``distances``: metres per slot (inf for empty slots). ``closest``: [distance, zone,
    slot index] of the closest present operator, or [inf, GREEN, -1] when nobody is present (an
    empty cell runs at the green speed). A present operator whose position is not finite is
    put at the base (distance 0, red): "seen but not placed" must never read as "nobody there".
    """

    def __init__(self, *, num_slots: int, p_WBase_xy: Sequence[float], S_a: float, S_b: float):
        super().__init__()
        if num_slots < 0:
            raise ValueError(f"num_slots={num_slots!r} must be >= 0")
        if not 0 < S_a < S_b:
            raise ValueError(f"zone boundaries S_a={S_a!r}, S_b={S_b!r} must satisfy 0 < S_a < S_b")
        self._n = num_slots
        self._p_WBase_xy = np.asarray(p_WBase_xy, dtype=float).reshape(2)
        self._S_a = float(S_a)
        self._S_b = float(S_b)
        self._states_port = self.DeclareVectorInputPort("operator_states", STATE_SIZE * num_slots)
        # The outputs depend on the input alone (not on time): cached between input changes.
        on_input = {self.input_port_ticket(self._states_port.get_index())}
        # The three outputs share one evaluation of the distances per input change.
        self._distances_cache = self.DeclareCacheEntry(
            "distances per slot, nan for an empty slot",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(num_slots)),
                calc=lambda context, value: value.set_value(self._compute_distances(context)),
            ),
            on_input,
        )
        self.DeclareVectorOutputPort(
            "zones", BasicVector(num_slots), self._CalcZones, prerequisites_of_calc=on_input
        )
        self.DeclareVectorOutputPort(
            "distances", BasicVector(num_slots), self._CalcDistances, prerequisites_of_calc=on_input
        )
        self.DeclareVectorOutputPort(
            "closest", BasicVector(3), self._CalcClosest, prerequisites_of_calc=on_input
        )

    @property
    def boundaries(self) -> tuple[float, float]:
        """(S_a, S_b), metres."""
        return self._S_a, self._S_b

    def _distances(self, context) -> np.ndarray:
        return self._distances_cache.Eval(context)

    def _compute_distances(self, context) -> np.ndarray:
        states = self._states_port.Eval(context).reshape(self._n, STATE_SIZE)
        d = np.linalg.norm(states[:, 0:2] - self._p_WBase_xy, axis=1)
        # A present operator whose position is unknown could be anywhere: at the base, red.
        d[~np.isfinite(d)] = 0.0
        d[states[:, 3] < 0.5] = np.nan
        return d

    def _CalcZones(self, context, output):
        output.SetFromVector(
            classify_distances(self._distances(context), S_a=self._S_a, S_b=self._S_b)
        )

    def _CalcDistances(self, context, output):
        d = self._distances(context)
        output.SetFromVector(np.where(np.isnan(d), NO_OPERATOR_DISTANCE, d))

    def _CalcClosest(self, context, output):
        d = self._distances(context)
        if self._n == 0 or np.all(np.isnan(d)):
            output.SetFromVector([NO_OPERATOR_DISTANCE, float(Zone.GREEN), -1.0])
            return
        i = int(np.nanargmin(d))
        zone = classify_distances(d[i : i + 1], S_a=self._S_a, S_b=self._S_b)[0]
        output.SetFromVector([d[i], float(zone), float(i)])
