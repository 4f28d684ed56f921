"""Camera geometry of the shipped cells: the one-camera cell's camera and the default cell's five.

The one-camera cell (:func:`default_camera`) is the paper's: one Kinect v1 over the -y side of
the table. It sees heads only on that side (README "Coverage"), so it runs only as a declared
experiment or behind fences (``fenced_cell``). The default cell (:func:`covered_cell_cameras`)
hangs five such Kinects from the ceiling so that every point of the protective area a person can
reach is seen with the whole head disc at every head height from 1.0 m to 1.95 m.
"""

import numpy as np
from pydrake.common.schema import Rotation, Transform
from pydrake.math import RollPitchYaw
from pydrake.systems.sensors import CameraConfig

CEILING_HEIGHT_M = 3.45


def looking_down_from(x: float, y: float, *, yaw_deg: float) -> Transform:
    """A camera body pose on the world frame, CEILING_HEIGHT_M above (x, y), looking straight
    down, its image's u axis turned by yaw_deg about the vertical."""
    return Transform(
        base_frame="world",
        translation=[x, y, CEILING_HEIGHT_M],
        rotation=Rotation(RollPitchYaw(np.deg2rad([180.0, 0.0, yaw_deg]))),
    )


def default_camera() -> CameraConfig:
    """The paper's Kinect v1 geometry, placed so that heads in all three zones are in view.

    640 x 480 at 30 Hz, fx = fy = 525 px, principal point at the image centre, 3.45 m above the
    floor looking straight down. At head height (1.75 m) the image covers about 2.07 m x 1.55 m,
    so a camera centred over the robot base could never see a head in the green zone: the
    camera sits 1.0 m off the base along -y with the image's long (u) axis along world +y,
    covering y in [-2.03, 0.03] m and x in [-0.78, 0.78] m at head height: red, yellow and the
    inner green zone on the -y side of the table. The pose is the `camera` frame of
    models/cell.dmd.yaml (tests/test_models.py checks that the two agree).
    """
    return CameraConfig(
        width=640,
        height=480,
        focal=CameraConfig.FocalLength(x=525.0, y=525.0),
        center_x=319.5,
        center_y=239.5,
        clipping_near=0.1,
        clipping_far=10.0,
        z_near=0.1,
        z_far=10.0,
        X_PB=looking_down_from(0.0, -1.0, yaw_deg=90.0),
        renderer_name="vtk",
        renderer_class="RenderEngineVtk",
        name="overhead_camera",
        fps=30.0,
        rgb=False,
        depth=True,
        label=True,
    )


# The default cell's ceiling cameras: (name, x, y, yaw in degrees), all 3.45 m up looking
# straight down with the default camera's intrinsics. A search over ceiling layouts
# (`benchmarks/search_camera_layout.py`, positions and a 0 / 90 degree yaw per camera, scored by
# `compute_coverage`) placed them; five is the fewest (README "Coverage", "Why five is the
# fewest"). The seams overlap by 1-2 cm at 1.95 m: a real installation calibrates them to about
# a centimetre.
COVERED_CELL_LAYOUT = (
    ("east", 0.98, -0.55, 90.0),
    ("north_east", 0.68, 0.93, 0.0),
    ("north_west", -0.99, 0.91, 0.0),
    ("west", -0.93, -0.56, 90.0),
    ("south", 0.00, -0.87, 90.0),
)


def covered_cell_cameras() -> list[CameraConfig]:
    """The default cell's cameras (:data:`COVERED_CELL_LAYOUT`), world-based poses."""
    cameras = []
    for name, x, y, yaw in COVERED_CELL_LAYOUT:
        camera = default_camera()
        camera.name = name
        camera.X_PB = looking_down_from(x, y, yaw_deg=yaw)
        cameras.append(camera)
    return cameras
