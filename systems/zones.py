"""Safety zones: classify each operator by its horizontal distance from the robot base."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, ValueProducer

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE
from barrierless.zone_names import Zone

ZONE_COLORS_RGBA: dict[Zone, tuple[float, float, float, float]] = {
    Zone.GREEN: (0.1, 0.7, 0.2, 1.0),
    Zone.YELLOW: (0.95, 0.8, 0.1, 1.0),
    Zone.RED: (0.85, 0.1, 0.1, 1.0),
}

# Distance reported for an empty slot and for "nobody in the cell".
NO_OPERATOR_DISTANCE = np.inf


class ZoneClassifier(WitnessFreeLeafSystem):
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
        self._base_xy = tuple(self._p_WBase_xy.tolist())
        self._S_a = float(S_a)
        self._S_b = float(S_b)
        self._states_port = self.DeclareVectorInputPort("operator_states", STATE_SIZE * num_slots)
        # The outputs depend on the input alone (not on time): cached between input changes.
        on_input = {self.input_port_ticket(self._states_port.get_index())}
        # The three outputs share one evaluation per input change: (zones, distances, closest).
        self._outputs_cache = self.DeclareCacheEntry(
            "zones, distances and closest operator",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(([], [], [])),
                calc=lambda context, value: value.set_value(self._compute_outputs(context)),
            ),
            on_input,
        )
        for name, size, k in (
            ("zones", num_slots, 0),
            ("distances", num_slots, 1),
            ("closest", 3, 2),
        ):
            self.DeclareVectorOutputPort(
                name,
                BasicVector(size),
                lambda context, output, k=k: output.SetFromVector(
                    self._outputs_cache.Eval(context)[k]
                ),
                prerequisites_of_calc=on_input,
            )

    @property
    def boundaries(self) -> tuple[float, float]:
        """(S_a, S_b), metres."""
        return self._S_a, self._S_b

    def _compute_outputs(self, context) -> tuple[list, list, list]:
        """(zones, distances, closest) as the outputs give them, in Python floats: a handful of
        values, for which numpy's per-call cost is many times the arithmetic (the operations of
        ``np.linalg.norm`` and ``classify_distances``, in the same order; tests/
        test_zones_supervisor.py holds them equal to those bit for bit)."""
        states = self._states_port.Eval(context).tolist()
        base_x, base_y = self._base_xy
        S_a, S_b = self._S_a, self._S_b
        zones, distances = [], []
        closest = [NO_OPERATOR_DISTANCE, float(Zone.GREEN), -1.0]
        for i in range(self._n):
            x, y, _, present = states[STATE_SIZE * i : STATE_SIZE * (i + 1)]
            if present < 0.5:
                zones.append(float(Zone.NONE))
                distances.append(NO_OPERATOR_DISTANCE)
                continue
            dx, dy = x - base_x, y - base_y
            d = math.sqrt(dx * dx + dy * dy)  # np.linalg.norm's sum of squares, in order
            if not math.isfinite(d):
                d = 0.0  # a present operator whose position is unknown: at the base, red
            zone = float(Zone.RED if d <= S_a else Zone.YELLOW if d <= S_b else Zone.GREEN)
            zones.append(zone)
            distances.append(d)
            if closest[2] < 0.0 or d < closest[0]:
                closest = [d, zone, float(i)]
        return zones, distances, closest
