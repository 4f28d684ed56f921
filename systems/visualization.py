"""Meshcat drawing of the SSM layer: zone rings on the floor and operators coloured by zone."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from barrierless.systems.operators import STATE_SIZE, OperatorShape
from barrierless.systems.zones import ZONE_COLORS_RGBA, Zone

_PREFIX = "/ssm"


class ZoneMeshcatVisualizer(LeafSystem):
    """Draws the zone rings once and, every ``publish_period``, each operator in its zone colour.

    Each operator is drawn three times (green, yellow, red variants) and only the variant of its
    current zone is visible; transforms and visibility go through Meshcat's recording times, so
    an exported recording replays the colours too.

    .. pydrake_system::
        name: ZoneMeshcatVisualizer
        input_ports:
        - operator_states
        - zones
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        shapes: Sequence[OperatorShape],
        p_WBase_xy: Sequence[float],
        boundaries: Sequence[float],
        publish_period: float,
    ):
        super().__init__()
        if not publish_period > 0:
            raise ValueError(f"publish_period={publish_period!r} must be > 0")
        self._meshcat = meshcat
        self._shapes = tuple(shapes)
        n = len(self._shapes)
        self._states_port = self.DeclareVectorInputPort("operator_states", STATE_SIZE * n)
        self._zones_port = self.DeclareVectorInputPort("zones", n)
        self._draw_rings(np.asarray(p_WBase_xy, dtype=float), boundaries)
        for i, shape in enumerate(self._shapes):
            for zone, rgba in ZONE_COLORS_RGBA.items():
                path = self._variant_path(i, zone)
                body_length = shape.height - 2 * shape.head_radius
                meshcat.SetObject(
                    f"{path}/body", Cylinder(shape.body_radius, body_length), Rgba(*rgba)
                )
                meshcat.SetTransform(f"{path}/body", RigidTransform([0, 0, body_length / 2]))
                meshcat.SetObject(f"{path}/head", Sphere(shape.head_radius), Rgba(*rgba))
                meshcat.SetTransform(
                    f"{path}/head", RigidTransform([0, 0, shape.height - shape.head_radius])
                )
                meshcat.SetProperty(path, "visible", zone == Zone.GREEN)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    @staticmethod
    def _variant_path(i: int, zone: Zone) -> str:
        return f"{_PREFIX}/operator_{i}/{zone.name.lower()}"

    def _draw_rings(self, center_xy: np.ndarray, boundaries: Sequence[float]) -> None:
        angles = np.linspace(0.0, 2 * np.pi, 129)
        for radius, zone in zip(boundaries, (Zone.RED, Zone.YELLOW), strict=True):
            points = np.vstack(
                [
                    center_xy[0] + radius * np.cos(angles),
                    center_xy[1] + radius * np.sin(angles),
                    np.full_like(angles, 0.005),
                ]
            )
            self._meshcat.SetLine(
                f"{_PREFIX}/rings/{zone.name.lower()}", points, 4.0, Rgba(*ZONE_COLORS_RGBA[zone])
            )

    def _Publish(self, context):
        t = context.get_time()
        states = self._states_port.Eval(context).reshape(-1, STATE_SIZE)
        zones = self._zones_port.Eval(context)
        for i in range(len(self._shapes)):
            x, y, _, present = states[i]
            self._meshcat.SetTransform(
                f"{_PREFIX}/operator_{i}", RigidTransform([x, y, 0.0]), time_in_recording=t
            )
            zone = int(round(zones[i]))
            for variant in ZONE_COLORS_RGBA:
                self._meshcat.SetProperty(
                    self._variant_path(i, variant),
                    "visible",
                    bool(present > 0.5 and variant == zone),
                    time_in_recording=t,
                )
