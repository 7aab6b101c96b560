"""Frames, rotations and the drone-to-target error.

Every convention used by the project is written once in ``docs/frames.md``; this module is its
executable form. Rotation matrices are named ``R_AB``: they map coordinates in frame B to frame A
(the columns of ``R_AB`` are B's axes expressed in A). Angles in the public API are degrees,
positions metres unless the name says ``_cm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Camera axes in the body frame for the default up-looking mount, image top toward the front:
#: x_C = y_B, y_C = -x_B, z_C = z_B.
R_BC_DEFAULT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def wrap_deg(angle_deg: float) -> float:
    """Wrap an angle to (-180, 180]."""
    a = math.fmod(angle_deg, 360.0)
    if a <= -180.0:
        a += 360.0
    elif a > 180.0:
        a -= 360.0
    return a


def wrap_deg_array(angle_deg: np.ndarray) -> np.ndarray:
    """Vectorised :func:`wrap_deg`."""
    a = np.fmod(np.asarray(angle_deg, dtype=float), 360.0)
    a = np.where(a <= -180.0, a + 360.0, a)
    wrapped: np.ndarray = np.where(a > 180.0, a - 360.0, a)
    return wrapped


def blend_angles_deg(a_deg: float, b_deg: float, weight_a: float) -> float:
    """Blend two headings on the circle: ``weight_a`` of ``a`` and the rest of ``b``."""
    return wrap_deg(b_deg + weight_a * wrap_deg(a_deg - b_deg))


def rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """``R_WB`` from roll, pitch, yaw: right-handed rotations about x, y, z applied Z-Y-X.

    Positive roll lowers the right side (y is left), positive pitch lowers the nose, positive
    yaw turns left, as in the Crazyflie state estimate once its legacy pitch sign is undone
    (the radio does that at the boundary; see docs/frames.md).
    """
    rotation: np.ndarray = (
        rot_z(math.radians(yaw_deg))
        @ rot_y(math.radians(pitch_deg))
        @ rot_x(math.radians(roll_deg))
    )
    return rotation


def matrix_to_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix` (degrees), valid away from pitch = +-90."""
    r = np.asarray(rotation)
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -r[2, 0]))))
    roll = math.degrees(math.atan2(r[2, 1], r[2, 2]))
    yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    return roll, pitch, yaw


def quaternion_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """Rotation matrix of a quaternion in (x, y, z, w) order, cflib's ``send_extpose`` and the
    motioncapture library's; normalised first (NaN matrix for a zero or non-finite one)."""
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not (math.isfinite(n) and n > 1e-12):
        return np.full((3, 3), np.nan)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0 (Shepperd: the largest of the four first,
    so no division by a small number)."""
    r = np.asarray(rotation, dtype=float)
    trace = float(r[0, 0] + r[1, 1] + r[2, 2])
    i = int(np.argmax([trace, r[0, 0], r[1, 1], r[2, 2]]))
    if i == 0:
        w = 0.5 * math.sqrt(max(0.0, 1.0 + trace))
        x, y, z = ((r[2, 1] - r[1, 2]), (r[0, 2] - r[2, 0]), (r[1, 0] - r[0, 1]))
        x, y, z = x / (4 * w), y / (4 * w), z / (4 * w)
    elif i == 1:
        x = 0.5 * math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2]))
        w, y, z = (
            (r[2, 1] - r[1, 2]) / (4 * x),
            (r[0, 1] + r[1, 0]) / (4 * x),
            (r[0, 2] + r[2, 0]) / (4 * x),
        )
    elif i == 2:
        y = 0.5 * math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2]))
        w, x, z = (
            (r[0, 2] - r[2, 0]) / (4 * y),
            (r[0, 1] + r[1, 0]) / (4 * y),
            (r[1, 2] + r[2, 1]) / (4 * y),
        )
    else:
        z = 0.5 * math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2]))
        w, x, y = (
            (r[1, 0] - r[0, 1]) / (4 * z),
            (r[0, 2] + r[2, 0]) / (4 * z),
            (r[1, 2] + r[2, 1]) / (4 * z),
        )
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


def rvec_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues vector to rotation matrix (numpy only, so frames do not need OpenCV)."""
    v = np.asarray(rvec, dtype=float).reshape(3)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rotation: np.ndarray = np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)
    return rotation


def matrix_to_rvec(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix to Rodrigues vector (numpy only)."""
    r = np.asarray(rotation, dtype=float)
    cos_t = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    theta = math.acos(cos_t)
    if theta < 1e-9:
        return np.zeros(3)
    if math.pi - theta < 1e-6:
        # Near 180 deg: axis from the symmetric part.
        m = (r + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(m), 0.0, None))
        i = int(np.argmax(axis))
        axis = m[:, i] / math.sqrt(max(m[i, i], 1e-12))
        return axis / np.linalg.norm(axis) * theta
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return axis / (2.0 * math.sin(theta)) * theta


@dataclass(frozen=True, slots=True)
class PoseError:
    """Drone-to-target error: target origin relative to the gear, in the level frame L."""

    x_cm: float
    y_cm: float
    z_cm: float
    psi_deg: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x_cm, self.y_cm, self.z_cm, self.psi_deg])

    @classmethod
    def from_array(cls, values: np.ndarray) -> PoseError:
        v = np.asarray(values, dtype=float).reshape(4)
        return cls(float(v[0]), float(v[1]), float(v[2]), wrap_deg(float(v[3])))

    @property
    def horizontal_cm(self) -> float:
        return math.hypot(self.x_cm, self.y_cm)

    def as_dict(self) -> dict[str, float]:
        return {"x_cm": self.x_cm, "y_cm": self.y_cm, "z_cm": self.z_cm, "psi_deg": self.psi_deg}


@dataclass(frozen=True, slots=True)
class CameraMount:
    """Where the camera sits on the drone: ``R_BC`` and the lens centre in B (metres)."""

    rotation_bc: np.ndarray
    position_b_m: np.ndarray

    @classmethod
    def from_tilt(
        cls, tilt_rpy_deg: tuple[float, float, float], position_b_m: tuple[float, float, float]
    ) -> CameraMount:
        """The default up-looking mount, tilted by roll/pitch/yaw about the body axes."""
        r = rpy_to_matrix(*tilt_rpy_deg) @ R_BC_DEFAULT
        return cls(r, np.asarray(position_b_m, dtype=float).reshape(3))

    @classmethod
    def default(cls) -> CameraMount:
        return cls(R_BC_DEFAULT.copy(), np.zeros(3))


def level_from_body(roll_deg: float, pitch_deg: float) -> np.ndarray:
    """``R_LB``: body to level frame, which only removes roll and pitch (yaw stays in L)."""
    r_lb: np.ndarray = rot_y(math.radians(pitch_deg)) @ rot_x(math.radians(roll_deg))
    return r_lb


def target_origin_in_camera(
    r_cm: np.ndarray, t_cm_m: np.ndarray, marker_offset_t_m: np.ndarray
) -> np.ndarray:
    """Target origin in C from one marker's OpenCV pose and the marker's offset in T."""
    offset_c_m = np.asarray(r_cm, float) @ np.asarray(marker_offset_t_m, float).reshape(3)
    origin_c_m: np.ndarray = np.asarray(t_cm_m, float).reshape(3) - offset_c_m
    return origin_c_m


def error_from_camera_pose(
    r_ct: np.ndarray,
    p_t_in_c_m: np.ndarray,
    mount: CameraMount,
    gear_b_m: np.ndarray,
    roll_deg: float = 0.0,
    pitch_deg: float = 0.0,
) -> PoseError:
    """The drone-to-target error from the target pose in the camera frame.

    Up comes from the drone's attitude (``roll_deg``, ``pitch_deg``), not from the marker's
    recovered tilt: only the target's position and the horizontal direction of x_T are used.
    """
    r_lb = level_from_body(roll_deg, pitch_deg)
    p_b = mount.rotation_bc @ np.asarray(p_t_in_c_m, float).reshape(3) + mount.position_b_m
    e_l = r_lb @ (p_b - np.asarray(gear_b_m, float).reshape(3))
    x_t_l = r_lb @ mount.rotation_bc @ np.asarray(r_ct, float)[:, 0]
    psi = math.degrees(math.atan2(x_t_l[1], x_t_l[0]))
    return PoseError(e_l[0] * 100.0, e_l[1] * 100.0, e_l[2] * 100.0, wrap_deg(psi))


def vision_tilt_deg(
    r_ct: np.ndarray, mount: CameraMount, roll_deg: float = 0.0, pitch_deg: float = 0.0
) -> float:
    """Angle between the marker's recovered -z_T and gravity-up: a diagnostic, not an input."""
    z_t_l = level_from_body(roll_deg, pitch_deg) @ mount.rotation_bc @ np.asarray(r_ct, float)[:, 2]
    return math.degrees(math.acos(max(-1.0, min(1.0, -float(z_t_l[2])))))


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid pose in the world frame: position (m) and ``R_W<frame>``."""

    position_m: np.ndarray
    rotation: np.ndarray

    @classmethod
    def from_xyz_rpy(
        cls, x_m: float, y_m: float, z_m: float, roll_deg: float, pitch_deg: float, yaw_deg: float
    ) -> Pose:
        return cls(np.array([x_m, y_m, z_m], float), rpy_to_matrix(roll_deg, pitch_deg, yaw_deg))


def ceiling_target_pose(x_m: float, y_m: float, ceiling_z_m: float, yaw_deg: float) -> Pose:
    """Pose of a target printed face-down on a ceiling: z_T points down into the room.

    ``yaw_deg`` is the heading of x_T in the world. With z_T down and x_T at ``yaw_deg``,
    y_T = z_T x x_T.
    """
    x_t = np.array([math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg)), 0.0])
    z_t = np.array([0.0, 0.0, -1.0])
    y_t = np.cross(z_t, x_t)
    return Pose(np.array([x_m, y_m, ceiling_z_m], float), np.column_stack([x_t, y_t, z_t]))


def target_in_camera(
    drone: Pose, target: Pose, mount: CameraMount
) -> tuple[np.ndarray, np.ndarray]:
    """``(R_CT, t_CT)``: the target frame seen from the camera, for rendering and truth."""
    r_wc = drone.rotation @ mount.rotation_bc
    p_wc = drone.position_m + drone.rotation @ mount.position_b_m
    r_ct = r_wc.T @ target.rotation
    t_ct = r_wc.T @ (target.position_m - p_wc)
    return r_ct, t_ct


def true_error(drone: Pose, target: Pose, gear_b_m: np.ndarray) -> PoseError:
    """Ground-truth error straight from world poses (simulator truth, tests)."""
    _roll, _pitch, yaw = matrix_to_rpy(drone.rotation)
    r_wl = rot_z(math.radians(yaw))
    p_g = drone.position_m + drone.rotation @ np.asarray(gear_b_m, float).reshape(3)
    e_l = r_wl.T @ (target.position_m - p_g)
    x_t_l = r_wl.T @ target.rotation[:, 0]
    psi = math.degrees(math.atan2(x_t_l[1], x_t_l[0]))
    return PoseError(e_l[0] * 100.0, e_l[1] * 100.0, e_l[2] * 100.0, wrap_deg(psi))


def error_to_world_offset_m(error: PoseError, yaw_deg: float) -> np.ndarray:
    """Horizontal and vertical error (L) rotated into W: where the target is from the gear."""
    e_l = np.array([error.x_cm, error.y_cm, error.z_cm]) / 100.0
    return rot_z(math.radians(yaw_deg)) @ e_l
