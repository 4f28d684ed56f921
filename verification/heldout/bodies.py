"""People of the held-out family: anthropometric bodies as two lofted triangle meshes each (the
head with its hair or headwear, and the rest of the body).

Measures are drawn per sex from normal distributions with the ANSUR II (2012) means and standard
deviations of :data:`ANSUR_II_MEAN_SD_MM` (Gordon et al. 2014, NATICK/TR-15/007; rounded), so
the family's people spread like a population (the training family draws uniformly over the
5th-95th percentile ranges instead), truncated to 2.5 standard deviations.

:func:`operator_bodies` builds the perception geometry of the cell's operators from an
``OperatorShape`` for ``make_station(..., operator_bodies=operator_bodies)``: the head's centre
sits where the station's truth puts it (``height - head_radius`` above the operator's frame), its
half height is ``head_radius``, its half length and half breadth are anthropometric shares of it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
from pydrake.math import RigidTransform

from barrierless.verification.heldout.meshes import (
    MeshBuilder,
    pose,
    profile_stack,
    ring_stack,
    transform,
    tube,
)

ANSUR_II_MEAN_SD_MM: dict[str, dict[str, tuple[float, float]]] = {
    # measure: {sex: (mean, standard deviation)}, millimetres.
    "stature": {"female": (1629.0, 64.0), "male": (1756.0, 69.0)},
    "head_length": {"female": (187.0, 6.5), "male": (197.0, 7.0)},
    "head_breadth": {"female": (146.0, 5.5), "male": (155.0, 5.5)},
    "head_height": {"female": (220.0, 10.0), "male": (232.0, 10.0)},
    "crown_to_shoulder_drop": {"female": (293.0, 16.0), "male": (314.0, 17.0)},
    "shoulder_breadth_bideltoid": {"female": (434.0, 25.0), "male": (510.0, 28.0)},
    "chest_depth": {"female": (240.0, 18.0), "male": (262.0, 20.0)},
    "neck_breadth": {"female": (104.0, 6.0), "male": (122.0, 7.0)},
}
HEADWEAR = ("none", "hair", "hair_bun", "cap", "hardhat", "hood", "beanie")
HEADWEAR_P = (0.12, 0.36, 0.08, 0.12, 0.14, 0.1, 0.08)
ARMS = ("down", "raise_one", "raise_both", "reach_one", "reach_both", "box", "phone", "hips")
ARMS_P = (0.32, 0.09, 0.06, 0.14, 0.1, 0.12, 0.09, 0.08)


@dataclasses.dataclass
class HeldoutPerson:
    """One held-out person in its own frame (x forward, z up, origin on the floor under the
    body axis), metres and radians; ``top`` is the top of the skull (crouching lowers it)."""

    stature: float
    top: float
    head_length: float
    head_breadth: float
    head_height: float
    drop: float
    shoulder_breadth: float
    chest_depth: float
    neck_breadth: float
    headwear: str
    hair_volume: float
    arms: str
    bend: float
    head_yaw: float
    head_pitch: float
    arm_angles: tuple[float, ...]

    @property
    def head_center_body(self) -> np.ndarray:
        """The head's centre before bending (person frame)."""
        return np.array([0.015, 0.0, self.top - self.head_height / 2])

    def hip(self) -> np.ndarray:
        return np.array([0.0, 0.0, min(0.53 * self.stature, self.top - self.drop - 0.35)])

    def bent(self) -> np.ndarray:
        """4x4 transform of the upper body (bent about the hip)."""
        hip = self.hip()
        return pose(p=hip) @ pose(pitch=self.bend) @ pose(p=-hip)

    def head_center(self) -> np.ndarray:
        return transform(self.head_center_body[None], self.bent())[0]

    @property
    def head_radius_equivalent(self) -> float:
        """The radius of the circle with the area of the head's horizontal section."""
        return math.sqrt(self.head_length * self.head_breadth) / 2


def _measure(rng: np.random.Generator, name: str, sex: str) -> float:
    mean, sd = ANSUR_II_MEAN_SD_MM[name][sex]
    return float(mean + sd * np.clip(rng.normal(), -2.5, 2.5)) / 1000.0


def sample_person(rng: np.random.Generator, *, posture: str | None = None) -> HeldoutPerson:
    """A held-out person drawn from the ANSUR II distributions (see the module docstring)."""
    sex = "female" if rng.random() < 0.5 else "male"
    m = {name: _measure(rng, name, sex) for name in ANSUR_II_MEAN_SD_MM}
    if posture is None:
        posture = str(rng.choice(["stand", "crouch", "bend"], p=[0.7, 0.12, 0.18]))
    top = m["stature"] * (rng.uniform(0.6, 0.75) if posture == "crouch" else 1.0)
    bend = rng.uniform(0.25, 1.2) if posture == "bend" else 0.0
    arms = str(rng.choice(ARMS, p=ARMS_P))
    return HeldoutPerson(
        stature=m["stature"],
        top=top,
        head_length=m["head_length"],
        head_breadth=m["head_breadth"],
        head_height=m["head_height"],
        drop=m["crown_to_shoulder_drop"],
        shoulder_breadth=m["shoulder_breadth_bideltoid"],
        chest_depth=m["chest_depth"],
        neck_breadth=m["neck_breadth"],
        headwear=str(rng.choice(HEADWEAR, p=HEADWEAR_P)),
        hair_volume=float(rng.uniform(0.004, 0.045)),
        arms=arms,
        bend=float(bend),
        head_yaw=float(
            rng.uniform(-math.pi, math.pi) if rng.random() < 0.3 else rng.normal(0, 0.5)
        ),
        head_pitch=float(np.clip(rng.normal(0.15, 0.25), -0.5, 0.8)),
        arm_angles=tuple(float(a) for a in rng.uniform(0.0, 1.0, size=6)),
    )


def _headwear(person: HeldoutPerson, builder: MeshBuilder, T_head: np.ndarray) -> None:
    a, b, c = person.head_length / 2, person.head_breadth / 2, person.head_height / 2
    wear, v = person.headwear, person.hair_volume
    if wear in ("hair", "hair_bun"):
        part = profile_stack(0.7 * c + v, a + 0.7 * v, b + 0.7 * v, fullness=0.55, exponent=2.2)
        builder.add(part, T_head @ pose(p=(-0.12 * a, 0.0, 0.3 * c)))
        if wear == "hair_bun":
            builder.add(
                profile_stack(0.04, 0.05, 0.05), T_head @ pose(p=(-a - 0.01, 0.0, 0.35 * c))
            )
    elif wear in ("cap", "beanie", "hardhat"):
        grow = {
            "cap": (1.05, 1.07, 1.06),
            "beanie": (1.06, 1.08, 1.12),
            "hardhat": (1.2, 1.26, 1.2),
        }
        gx, gy, gz = grow[wear]
        phi = np.linspace(0.0, np.pi / 2, 7)[:-1]
        z = np.concatenate([[0.25 * c], 0.25 * c + (gz - 0.25) * c * np.sin(phi[1:])])
        r = np.concatenate([[1.0], np.cos(phi[1:]) ** 0.6])
        builder.add(ring_stack(z, gx * a * r, gy * b * r, exponent=2.3), T_head)
        if wear == "cap":
            visor = ring_stack([0.3 * c, 0.32 * c], [0.06, 0.06], [0.8 * b, 0.8 * b], exponent=3)
            builder.add(visor, T_head @ pose(p=(a + 0.04, 0.0, 0.0)))
        elif wear == "hardhat":
            brim = ring_stack([0.24 * c, 0.27 * c], [1.5 * a] * 2, [1.42 * b] * 2, exponent=2.0)
            builder.add(brim, T_head @ pose(p=(0.03, 0.0, 0.0)))
    elif wear == "hood":
        part = profile_stack(1.3 * c, 1.3 * a, 1.3 * b, fullness=0.5, exponent=2.1)
        builder.add(part, T_head @ pose(p=(-0.25 * a, 0.0, -0.05 * c)))


def person_meshes(
    person: HeldoutPerson, X: np.ndarray | None = None
) -> tuple[MeshBuilder, MeshBuilder, np.ndarray]:
    """The head (with headwear) and body meshes of a person placed by the 4x4 transform X
    (default: the person's own frame), and the head's centre in that frame."""
    X = np.eye(4) if X is None else X
    B = X @ person.bent()
    head, body = MeshBuilder(), MeshBuilder()
    a, b, c = person.head_length / 2, person.head_breadth / 2, person.head_height / 2
    T_head = (
        B @ pose(p=person.head_center_body) @ pose(yaw=person.head_yaw, pitch=person.head_pitch)
    )
    head.add(profile_stack(c, a, b, fullness=0.62, exponent=2.3, levels=12, cx_slope=-0.12), T_head)
    _headwear(person, head, T_head)
    # Torso: hip, waist, chest, the shoulder line, the trapezius; squarish rings.
    shoulder_z = person.top - person.drop
    hip = person.hip()
    d, w = person.chest_depth / 2, person.shoulder_breadth / 2
    z = np.array(
        [hip[2] - 0.1, hip[2] + 0.05, shoulder_z - 0.22, shoulder_z - 0.04, shoulder_z + 0.05]
    )
    rx = np.array([0.85 * d, 0.8 * d, d, 0.85 * d, 0.45 * d])
    ry = np.array([0.7 * w, 0.62 * w, 0.78 * w, w, 0.55 * w])
    body.add(ring_stack(z, rx, ry, exponent=2.6, sides=24), B)
    neck_r = person.neck_breadth / 2
    neck_top = transform(person.head_center_body[None] - [[0.02, 0, 0.02]], B)[0]
    body.add(tube(transform(np.array([[0.0, 0.0, shoulder_z]]), B)[0], neck_top, neck_r, neck_r))
    # Legs: straight down, or folded forward when crouching.
    for side in (-1.0, 1.0):
        p_hip = transform(np.array([[0.0, side * 0.09, hip[2]]]), X)[0]
        p_ankle = transform(np.array([[0.02, side * 0.12, 0.06]]), X)[0]
        drop = p_hip[2] - p_ankle[2]
        if drop < 0.8 * person.stature * 0.5:  # folded: the knee sticks out in front
            knee = transform(np.array([[0.35, side * 0.13, 0.45 * drop + 0.1]]), X)[0]
            body.add(tube(p_hip, knee, 0.085, 0.06))
            body.add(tube(knee, p_ankle, 0.06, 0.045))
        else:
            body.add(tube(p_hip, p_ankle, 0.085, 0.05))
    _arms(person, body, B, shoulder_z, w)
    return head, body, transform(person.head_center_body[None], B)[0]


def _arms(person: HeldoutPerson, body: MeshBuilder, B: np.ndarray, shoulder_z: float, w: float):
    upper, fore = 0.19 * person.stature, 0.16 * person.stature
    t = person.arm_angles
    sides = {"raise_one": [1.0], "reach_one": [-1.0], "phone": [1.0]}.get(person.arms, [1.0, -1.0])
    for k, side in enumerate((1.0, -1.0)):
        shoulder = np.array([0.0, side * (w - 0.05), shoulder_z - 0.03])
        active = side in sides
        arms = person.arms if active else "down"
        if arms == "down":
            e_dir = [0.05 + 0.1 * t[k], side * 0.15 * t[k + 2], -1.0]
            f_dir = [0.2 + 0.5 * t[k + 4], side * 0.05, -1.0]
        elif arms.startswith("raise"):
            e_dir = [0.2 * t[k], side * (0.2 + 0.5 * t[k + 2]), 1.0]
            f_dir = [0.3 * t[k + 4], side * 0.2, 1.0]
        elif arms.startswith("reach"):
            e_dir = [1.0, side * 0.3 * t[k], -0.3 + 0.6 * t[k + 2]]
            f_dir = [1.0, -side * 0.2 * t[k + 4], -0.2 + 0.6 * t[k]]
        elif arms == "box":
            e_dir = [0.6, side * 0.1, -0.8]
            f_dir = [1.0, -side * 0.25, 0.1]
        elif arms == "phone":
            e_dir = [0.1, side * 0.1, -1.0]
            f_dir = [0.6, -side * 0.5, 0.8]
        else:  # hands on hips
            e_dir = [-0.4, side * 1.0, -0.6]
            f_dir = [0.5, -side * 0.6, -0.6]
        elbow = shoulder + upper * np.asarray(e_dir) / np.linalg.norm(e_dir)
        wrist = elbow + fore * np.asarray(f_dir) / np.linalg.norm(f_dir)
        p = transform(np.vstack([shoulder, elbow, wrist]), B)
        body.add(tube(p[0], p[1], 0.05, 0.04))
        body.add(tube(p[1], p[2], 0.04, 0.032))
        body.add(profile_stack(0.05, 0.045, 0.03), pose(p=p[2]))
        if arms == "box" and side == 1.0:
            size = 0.2 + 0.2 * t[5]
            centre = transform(
                np.array([wrist * [1.0, 0.0, 1.0] + [0.5 * size - 0.05, 0, 0.05]]), B
            )[0]
            box_z = np.array([-0.5, 0.5]) * size * 0.8
            body.add(
                ring_stack(box_z, [size / 2] * 2, [0.6 * size] * 2, exponent=10), pose(p=centre)
            )


def operator_person(shape, slot: int) -> tuple[HeldoutPerson, float]:
    """The held-out person that :func:`operator_bodies` dresses the cell's operator ``shape``
    in slot ``slot`` as, and the yaw of its head and body in the world (rad; the operator's
    frame only translates, so the head faces that way all trial long)."""
    key = f"{shape.name}|{slot}|{shape.height:.6f}|{shape.head_radius:.6f}|{shape.body_radius:.6f}"
    seed = int.from_bytes(hashlib.sha256(key.encode()).digest()[:8], "little")
    rng = np.random.default_rng(seed)
    person = sample_person(rng, posture="stand")
    r = shape.head_radius
    person.head_height = 2 * r
    person.head_length = 2 * r * rng.uniform(0.8, 0.95)
    person.head_breadth = 2 * r * rng.uniform(0.63, 0.75)
    person.top = shape.height
    person.stature = shape.height
    person.bend = float(rng.uniform(0.0, 0.35)) if rng.random() < 0.3 else 0.0
    return person, float(rng.uniform(-math.pi, math.pi))


def operator_bodies(shape, slot: int) -> list[tuple[str, object, object]]:
    """The held-out perception geometry of the cell's operator ``shape`` (an ``OperatorShape``) in
    slot ``slot``: ``(name, Mesh, X_FG)`` of its head and body, for ``OperatorMotion``'s
    ``perception_bodies``. Drawn from a hash of the shape and slot (a trial's operators keep
    their bodies); the head's centre is at ``(0, 0, height - head_radius)`` of the operator's
    frame, the head's half height is ``head_radius``."""
    person, yaw = operator_person(shape, slot)
    r = shape.head_radius
    centre = transform(person.head_center_body[None], pose(yaw=yaw) @ person.bent())[0]
    X = pose(p=(-centre[0], -centre[1], 0.0)) @ pose(yaw=yaw)
    head, body, p_head = person_meshes(person, X)
    assert abs(p_head[0]) < 1e-9 and abs(p_head[1]) < 1e-9
    # Bending lowers the head: raise the whole person so that the head stays where the truth is.
    lift = shape.height - r - p_head[2]
    X_lift = RigidTransform([0.0, 0.0, lift])
    return [
        ("heldout_head", head.mesh(f"operator_{slot}_head.obj"), X_lift),
        ("heldout_body", body.mesh(f"operator_{slot}_body.obj"), X_lift),
    ]
