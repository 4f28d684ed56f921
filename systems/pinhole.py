"""Pinhole projection: a CameraConfig's intrinsics and pose, world points <-> pixels.

Drake's camera convention: +z out of the lens, +x to the right (image u), +y down (image v);
pixel (row j, column i) is centred at (u = i, v = j). :func:`project_points` and
:func:`deproject_pixels` map between world points and pixels with the camera's intrinsics ``K``
and pose ``X_WC``; :func:`check_intrinsics` is the one check of a ``K``.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraConfig, CameraInfo


def camera_intrinsics(camera: CameraConfig) -> CameraInfo:
    """The intrinsics of a CameraConfig (the model that the rendered images follow).

    Args:
        camera: The configuration.

    Returns:
        The depth camera's intrinsics as configured (not the render camera's, see
        :func:`make_render_cameras`).
    """
    try:
        _, depth = camera.MakeCameras()
    except RuntimeError as error:
        raise ValueError(f"camera {camera.name!r}: {error}") from error
    return depth.core().intrinsics()


def intrinsic_matrix(camera: CameraConfig) -> np.ndarray:
    """The 3x3 intrinsic matrix of a CameraConfig's depth camera (as configured)."""
    return np.asarray(camera_intrinsics(camera).intrinsic_matrix(), dtype=float)


def camera_pose(camera: CameraConfig) -> RigidTransform:
    """X_RC: the depth sensor's pose in the frame that ``camera.X_PB`` is given in (its
    base_frame is ignored): camera body X_PB times the sensor's pose in the body (X_BD)."""
    _, depth_camera = camera.MakeCameras()
    X_PB = RigidTransform(camera.X_PB.GetDeterministicValue())
    return X_PB @ depth_camera.core().sensor_pose_in_camera_body()


def _pose_matrix(X_WC: RigidTransform | np.ndarray) -> np.ndarray:
    if isinstance(X_WC, RigidTransform):
        return X_WC.GetAsMatrix4()
    matrix = np.asarray(X_WC, dtype=float)
    if matrix.shape != (4, 4):
        raise ValueError(f"X_WC.shape={matrix.shape!r} must be (4, 4) or a RigidTransform")
    return matrix


def check_intrinsics(K: np.ndarray) -> np.ndarray:
    """``K`` as a float (3, 3) array.

    Raises:
        ValueError: If K is not (3, 3) or its focal lengths fx, fy are not > 0.
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K must be a (3, 3) intrinsic matrix with fx, fy > 0; got {K!r}")
    return K


def project_points(K: np.ndarray, X_WC: RigidTransform | np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """Projects world points to pixels (u right, v down; pixel centres at integers).

    Args:
        K: The 3x3 intrinsic matrix.
        X_WC: The camera pose in the world (RigidTransform or 4x4 matrix).
        p_W: Points in the world, shape (N, 3).

    Returns:
        Pixels (u, v), shape (N, 2); nan for points not in front of the camera (z_C <= 0).
    """
    return project_with(check_intrinsics(K), camera_from_world(X_WC), p_W)


def camera_from_world(X_WC: RigidTransform | np.ndarray) -> np.ndarray:
    """T_CW, the 4x4 matrix that :func:`project_points` maps world points with."""
    return np.linalg.inv(_pose_matrix(X_WC))


def project_with(K: np.ndarray, T_CW: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """:func:`project_points` with a checked ``K`` and T_CW from :func:`camera_from_world`
    (for a caller that projects with one camera many times)."""
    p_W = np.asarray(p_W, dtype=float).reshape(-1, 3)
    p_C = p_W @ T_CW[:3, :3].T + T_CW[:3, 3]
    z = p_C[:, 2, None]
    # Divided only in front of the camera (the rest stays nan): no warnings to silence.
    return np.divide((p_C @ K.T)[:, :2], z, out=np.full((len(p_C), 2), np.nan), where=z > 0)


def deproject_pixels(
    K: np.ndarray, X_WC: RigidTransform | np.ndarray, uv: np.ndarray, depth_z: np.ndarray
) -> np.ndarray:
    """World points seen at pixels with given depths along the optical axis.

    Args:
        K: The 3x3 intrinsic matrix.
        X_WC: The camera pose in the world (RigidTransform or 4x4 matrix).
        uv: Pixels (u, v), shape (N, 2).
        depth_z: Depth of each pixel along the camera's z axis (as in a depth image), metres,
            shape (N,).

    Returns:
        The points in the world, shape (N, 3).
    """
    K = check_intrinsics(K)
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    depth_z = np.asarray(depth_z, dtype=float).reshape(-1)
    if depth_z.shape[0] != uv.shape[0]:
        raise ValueError(f"len(depth_z)={depth_z.shape[0]} != len(uv)={uv.shape[0]}")
    rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T
    p_C = rays * depth_z[:, None]
    T_WC = _pose_matrix(X_WC)
    return p_C @ T_WC[:3, :3].T + T_WC[:3, 3]
