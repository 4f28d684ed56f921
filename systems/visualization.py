"""Meshcat drawing of the SSM layer: zone rings, the true operators, and what the safety
function sees, coloured by zone; in the dynamic modes the stop zones around the monitored links,
in the avoidance mode the obstacles and the detours."""

from collections.abc import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform

from barrierless.systems.leaf_system import WitnessFreeLeafSystem
from barrierless.systems.operators import STATE_SIZE, OperatorShape, frame_height
from barrierless.systems.zones import ZONE_COLORS_RGBA, Zone

_PREFIX = "/ssm"
_TRUTH_RGBA = (0.55, 0.55, 0.6, 0.45)
# Size of the marker drawn for a seen operator: a head sphere at the seen height and a disc on
# the floor at the seen position.
_SEEN_HEAD_RADIUS = 0.12
_SEEN_DISC_RADIUS = 0.30


def overview_camera(p_WBase_xy: Sequence[float], radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, target) of a view of the whole cell: from above a corner, higher than
    anyone's head and farther out than the outer ring, so that no operator stands between the
    view and the robot (Meshcat's default view sits at head height)."""
    reach = float(radius) + 1.0
    base = np.array([*np.asarray(p_WBase_xy, dtype=float)[:2], 0.0])
    return base + [0.9 * reach, -1.5 * reach, 1.6 * reach], base + [0.0, 0.0, 0.4]


class ZoneMeshcatVisualizer(WitnessFreeLeafSystem):
    """Draws the zone rings once and, every ``publish_period``, the operators.

    Two layers: ``/ssm/truth/operator_i`` is each true operator (translucent grey body and
    head); ``/ssm/seen/slot_j`` is what the safety function sees in slot j (an estimated head at
    its estimated height over a floor disc), drawn in the colour of its zone, as the paper draws
    its operators. The view opens on :func:`overview_camera`. Each seen marker exists in three colour variants of which only the current
    zone's is visible; transforms and visibility carry Meshcat recording times, so an exported
    recording replays the colours too.

    .. pydrake_system::
        name: ZoneMeshcatVisualizer
        input_ports:
        - true_states
        - seen_states
        - zones
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        shapes: Sequence[OperatorShape],
        num_slots: int,
        p_WBase_xy: Sequence[float],
        boundaries: Sequence[float],
        publish_period: float,
    ):
        super().__init__()
        if not publish_period > 0:
            raise ValueError(f"publish_period={publish_period!r} must be > 0")
        self._meshcat = meshcat
        self._shapes = tuple(shapes)
        self._num_slots = int(num_slots)
        self._true_port = self.DeclareVectorInputPort("true_states", STATE_SIZE * len(self._shapes))
        self._seen_port = self.DeclareVectorInputPort("seen_states", STATE_SIZE * self._num_slots)
        self._zones_port = self.DeclareVectorInputPort("zones", self._num_slots)
        self._draw_rings(np.asarray(p_WBase_xy, dtype=float), boundaries)
        self.camera_pose = overview_camera(p_WBase_xy, max(boundaries))
        meshcat.SetCameraPose(*self.camera_pose)
        for i, shape in enumerate(self._shapes):
            path = f"{_PREFIX}/truth/operator_{i}"
            body_length = shape.height - 2 * shape.head_radius
            meshcat.SetObject(
                f"{path}/body", Cylinder(shape.body_radius, body_length), Rgba(*_TRUTH_RGBA)
            )
            meshcat.SetTransform(f"{path}/body", RigidTransform([0, 0, body_length / 2]))
            meshcat.SetObject(f"{path}/head", Sphere(shape.head_radius), Rgba(*_TRUTH_RGBA))
            meshcat.SetTransform(
                f"{path}/head", RigidTransform([0, 0, shape.height - shape.head_radius])
            )
        for j in range(self._num_slots):
            for zone, rgba in ZONE_COLORS_RGBA.items():
                path = self._variant_path(j, zone)
                meshcat.SetObject(f"{path}/head", Sphere(_SEEN_HEAD_RADIUS), Rgba(*rgba))
                meshcat.SetObject(f"{path}/disc", Cylinder(_SEEN_DISC_RADIUS, 0.02), Rgba(*rgba))
                meshcat.SetTransform(f"{path}/disc", RigidTransform([0, 0, 0.01]))
                meshcat.SetProperty(path, "visible", False)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    @staticmethod
    def _variant_path(j: int, zone: Zone) -> str:
        return f"{_PREFIX}/seen/slot_{j}/{zone.name.lower()}"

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
        truth = self._true_port.Eval(context).reshape(-1, STATE_SIZE)
        for i, shape in enumerate(self._shapes):
            x, y, height = truth[i, 0:3]
            self._meshcat.SetTransform(
                f"{_PREFIX}/truth/operator_{i}",
                RigidTransform([x, y, frame_height(height, shape.height)]),
                time_in_recording=t,
            )
        seen = self._seen_port.Eval(context).reshape(-1, STATE_SIZE)
        zones = self._zones_port.Eval(context)
        for j in range(self._num_slots):
            x, y, height, present = seen[j]
            zone = int(round(zones[j]))
            self._meshcat.SetTransform(
                f"{_PREFIX}/seen/slot_{j}", RigidTransform([x, y, 0.0]), time_in_recording=t
            )
            for variant in ZONE_COLORS_RGBA:
                path = self._variant_path(j, variant)
                visible = bool(present > 0.5 and variant == zone)
                self._meshcat.SetProperty(path, "visible", visible, time_in_recording=t)
                if visible:
                    self._meshcat.SetTransform(
                        f"{path}/head",
                        RigidTransform([0, 0, max(height - _SEEN_HEAD_RADIUS, 0.0)]),
                        time_in_recording=t,
                    )


# The dynamic modes' zones: translucent spheres, green while clear, red while violated.
_LINK_ZONE_RGBA = {"clear": (0.1, 0.8, 0.2, 0.18), "violated": (0.9, 0.1, 0.1, 0.35)}
# The avoidance mode's obstacles (orange columns) and detours (blue polylines of the tcp).
_OBSTACLE_RGBA = (1.0, 0.55, 0.0, 0.3)
_OBSTACLE_LENGTH_M = 2.5
_DETOUR_RGBA = (0.1, 0.3, 1.0, 1.0)
_DETOUR_LINE_WIDTH = 3.0


class DynamicZoneMeshcatVisualizer(WitnessFreeLeafSystem):
    """Draws the dynamic modes' stop zones around the monitored links, coloured by state.

    ``link_zones`` is the :class:`~barrierless.systems.link_clearance.LinkClearanceMonitor`'s
    output: per monitored geometry its centre, the radius of a sphere holding its stop zone
    (bounding radius + the required distance, 0.2 m in ``dynamic``, S_p in ``dynamic_iso``) and
    whether a seen operator violates it. ``/ssm/dynamic_zones/<name>`` is posed at the centre
    and scaled to the radius every ``publish_period``; of its two unit spheres ``clear``
    (green) and ``violated`` (red) only the current state's is visible. Transforms and
    properties carry recording times, so replay.html replays them.

    .. pydrake_system::
        name: DynamicZoneMeshcatVisualizer
        input_ports:
        - link_zones
    """

    def __init__(self, *, meshcat: Meshcat, names: Sequence[str], publish_period: float):
        super().__init__()
        if not publish_period > 0:
            raise ValueError(f"publish_period={publish_period!r} must be > 0")
        if not names:
            raise ValueError(f"names={names!r}: no monitored geometry to draw")
        self._meshcat = meshcat
        self._paths = [f"{_PREFIX}/dynamic_zones/{name}" for name in names]
        self._zones_port = self.DeclareVectorInputPort("link_zones", 5 * len(self._paths))
        for path in self._paths:
            for state, rgba in _LINK_ZONE_RGBA.items():
                meshcat.SetObject(f"{path}/{state}", Sphere(1.0), Rgba(*rgba))
            meshcat.SetProperty(f"{path}/violated", "visible", False)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    def paths(self) -> list[str]:
        """The Meshcat path of each monitored geometry's zone."""
        return list(self._paths)

    def _Publish(self, context):
        t = context.get_time()
        zones = self._zones_port.Eval(context).reshape(-1, 5)
        for path, (x, y, z, radius, violated) in zip(self._paths, zones, strict=True):
            self._meshcat.SetTransform(path, RigidTransform([x, y, z]), time_in_recording=t)
            self._meshcat.SetProperty(path, "scale", [float(radius)] * 3, time_in_recording=t)
            self._meshcat.SetProperty(f"{path}/clear", "visible", not violated, time_in_recording=t)
            self._meshcat.SetProperty(
                f"{path}/violated", "visible", bool(violated), time_in_recording=t
            )


class AvoidanceMeshcatVisualizer(WitnessFreeLeafSystem):
    """Draws the avoidance mode's obstacles and detours.

    ``/ssm/avoidance/obstacle_j`` is seen slot j as the replanner's obstacle: an orange column
    of radius ``obstacle_radius`` (seen radius + margin) from the seen height + radius down,
    visible while the slot holds an operator. Each detour the replanner offers
    (``detour_points``, the tcp along it) becomes ``/ssm/avoidance/detour_<k>``, a blue
    polyline shown from the publish that first sees it until the replanner stops offering or
    running it. Meshcat records no geometry changes, so every detour line is in the recording
    from its start, hidden until its time; the visualizer remembers which lines it has drawn
    (Meshcat's side, not simulation state).

    .. pydrake_system::
        name: AvoidanceMeshcatVisualizer
        input_ports:
        - seen_states
        - detour_points
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        num_slots: int,
        obstacle_radius: float,
        publish_period: float,
    ):
        super().__init__()
        if not publish_period > 0:
            raise ValueError(f"publish_period={publish_period!r} must be > 0")
        if not obstacle_radius > 0:
            raise ValueError(f"obstacle_radius={obstacle_radius!r} must be > 0")
        self._meshcat = meshcat
        self._num_slots = int(num_slots)
        self._radius = float(obstacle_radius)
        self._seen_port = self.DeclareVectorInputPort("seen_states", STATE_SIZE * self._num_slots)
        self._detour_port = self.DeclareAbstractInputPort(
            "detour_points", AbstractValue.Make(np.zeros((0, 3)))
        )
        for j in range(self._num_slots):
            path = f"{_PREFIX}/avoidance/obstacle_{j}"
            meshcat.SetObject(
                path, Cylinder(self._radius, _OBSTACLE_LENGTH_M), Rgba(*_OBSTACLE_RGBA)
            )
            meshcat.SetProperty(path, "visible", False)
        self._detours: list[bytes] = []  # the points of each detour line drawn, in order
        self._shown = -1  # the detour line visible now, -1: none
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    def detour_paths(self) -> list[str]:
        """The Meshcat paths of the detour lines drawn so far."""
        return [f"{_PREFIX}/avoidance/detour_{k}" for k in range(len(self._detours))]

    def _Publish(self, context):
        t = context.get_time()
        seen = self._seen_port.Eval(context).reshape(-1, STATE_SIZE)
        for j in range(self._num_slots):
            x, y, height, present = seen[j]
            path = f"{_PREFIX}/avoidance/obstacle_{j}"
            shown = bool(present > 0.5 and np.all(np.isfinite([x, y, height])))
            self._meshcat.SetProperty(path, "visible", shown, time_in_recording=t)
            if shown:
                top = height + self._radius
                self._meshcat.SetTransform(
                    path,
                    RigidTransform([x, y, top - 0.5 * _OBSTACLE_LENGTH_M]),
                    time_in_recording=t,
                )
        points = np.asarray(self._detour_port.Eval(context), dtype=float).reshape(-1, 3)
        index = -1
        if len(points) >= 2:
            key = points.tobytes()
            if key not in self._detours:
                self._detours.append(key)
                path = f"{_PREFIX}/avoidance/detour_{len(self._detours) - 1}"
                self._meshcat.SetLine(path, points.T, _DETOUR_LINE_WIDTH, Rgba(*_DETOUR_RGBA))
                self._meshcat.SetProperty(path, "visible", False, time_in_recording=0.0)
            index = self._detours.index(key)
        if index != self._shown:
            for k, visible in ((self._shown, False), (index, True)):
                if k >= 0:
                    self._meshcat.SetProperty(
                        f"{_PREFIX}/avoidance/detour_{k}", "visible", visible, time_in_recording=t
                    )
            self._shown = index
