"""Piecewise polynomial trajectories of the high-level commander (poly4d and compressed).

What the firmware's ``pptraj.c``, ``pptraj_compressed.c`` and ``planner.c`` compute, written
here from their published definitions: a piece is four degree-7 polynomials in time (x, y, z,
yaw in radians) with a duration; a piecewise trajectory plays its pieces in order, stretched
by a timescale, optionally reversed, shifted and rotated about z for relative starts; a
compressed trajectory stores a start point and pieces of Bezier control points (0, 1, 3 or 7
per axis: constant, linear, cubic, degree 7), millimetres and tenths of a degree as int16,
durations in ms, ending at a zero duration. Take-off, landing and go-to plan one degree-7 piece
from the current setpoint (position, velocity, acceleration) to rest with zero jerk at both
ends. A spiral is one such piece too, between the spiral's own position, velocity and
acceleration at its two ends (``plan_spiral``). Uploaded memory layouts: a poly4d is 33 little-endian floats (8 x, 8 y, 8 z, 8 yaw,
duration), 132 bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Protocol

from groundstation.frames import wrap_deg
from groundstation.sim.schedule import lasted

GRAVITY_MPS2 = 9.81
PP_SIZE = 8
POLY4D_FORMAT = "<33f"
POLY4D_SIZE = struct.calcsize(POLY4D_FORMAT)  # 132

Vec = tuple[float, float, float]
Poly = list[float]


def polyval(p: Poly, t: float) -> float:
    x = 0.0
    for c in reversed(p):
        x = x * t + c
    return x


def polyder(p: Poly) -> Poly:
    return [i * p[i] for i in range(1, len(p))] + [0.0]


def stretch_time(p: Poly, s: float) -> Poly:
    """p(t / s): the same curve played ``s`` times slower."""
    return [c / s**i for i, c in enumerate(p)]


def reflect(p: Poly) -> Poly:
    """p(-t)."""
    return [-c if i % 2 else c for i, c in enumerate(p)]


def linear(duration_s: float, x0: float, x1: float) -> Poly:
    return [x0, (x1 - x0) / duration_s] + [0.0] * (PP_SIZE - 2)


def poly7_nojerk(
    duration_s: float, x0: float, dx0: float, ddx0: float, xf: float, dxf: float, ddxf: float
) -> Poly:
    """Degree-7 polynomial from (x0, dx0, ddx0) to (xf, dxf, ddxf) with zero end jerks."""
    T = duration_s
    if T <= 0.0:
        return [xf, dxf, ddxf / 2] + [0.0] * (PP_SIZE - 3)
    # Solve the 4 remaining coefficients c4..c7 from the end conditions (x, v, a, jerk = 0).
    a0, a1, a2 = x0, dx0, ddx0 / 2
    rx = xf - (a0 + a1 * T + a2 * T**2)
    rv = dxf - (a1 + 2 * a2 * T)
    ra = ddxf - 2 * a2
    rj = 0.0
    rows = [
        [T**4, T**5, T**6, T**7, rx],
        [4 * T**3, 5 * T**4, 6 * T**5, 7 * T**6, rv],
        [12 * T**2, 20 * T**3, 30 * T**4, 42 * T**5, ra],
        [24 * T, 60 * T**2, 120 * T**3, 210 * T**4, rj],
    ]
    c = _solve4(rows)
    return [a0, a1, a2, 0.0, *c]


def _solve4(rows: list[list[float]]) -> list[float]:
    """Gauss-Jordan elimination with partial pivoting on a 4x5 augmented matrix."""
    m = [r[:] for r in rows]
    n = 4
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(m[r][col]))
        m[col], m[pivot] = m[pivot], m[col]
        pv = m[col][col]
        m[col] = [v / pv for v in m[col]]
        for r in range(n):
            if r != col and m[r][col] != 0.0:
                f = m[r][col]
                m[r] = [a - f * b for a, b in zip(m[r], m[col])]
    return [m[r][n] for r in range(n)]


def bezier(duration_s: float, points: list[float]) -> Poly:
    """Polynomial in t (0..duration) of the Bezier curve with these control points."""
    n = len(points)
    if n == 0:
        return [0.0] * PP_SIZE
    if n == 1:
        return [points[0]] + [0.0] * (PP_SIZE - 1)
    if n == 2:
        return linear(duration_s, points[0], points[1])
    degree = min(n, PP_SIZE) - 1
    coeffs = []
    for j in range(degree + 1):
        # j-th power coefficient in s = t / T: C(n, j) * sum_i (-1)^(j-i) C(j, i) P_i
        total = sum((-1) ** (j - i) * math.comb(j, i) * points[i] for i in range(j + 1))
        coeffs.append(math.comb(degree, j) * total)
    coeffs += [0.0] * (PP_SIZE - len(coeffs))
    return stretch_time(coeffs, duration_s)


@dataclass(frozen=True, slots=True)
class TrajEval:
    """One evaluation: position, velocity, acceleration (m), yaw (rad) and yaw rate (rad/s)."""

    pos: Vec
    vel: Vec
    acc: Vec
    yaw_rad: float
    yaw_rate_rps: float

    @property
    def yaw_deg(self) -> float:
        return wrap_deg(math.degrees(self.yaw_rad))

    def stopped(self) -> TrajEval:
        return TrajEval(self.pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), self.yaw_rad, 0.0)


@dataclass(frozen=True, slots=True)
class Piece:
    duration_s: float
    x: Poly
    y: Poly
    z: Poly
    yaw: Poly

    @classmethod
    def unpack(cls, data: bytes) -> Piece:
        v = struct.unpack(POLY4D_FORMAT, data[:POLY4D_SIZE])
        return cls(v[32], list(v[0:8]), list(v[8:16]), list(v[16:24]), list(v[24:32]))

    def transformed(self, scale_time: float = 1.0, reverse: bool = False) -> Piece:
        polys = [self.x, self.y, self.z, self.yaw]
        if scale_time != 1.0:
            polys = [stretch_time(p, scale_time) for p in polys]
        if reverse:
            polys = [reflect(p) for p in polys]
        return Piece(self.duration_s * scale_time, *polys)

    def eval(self, t: float) -> TrajEval:
        dx, dy, dz, dyaw = (polyder(p) for p in (self.x, self.y, self.z, self.yaw))
        ax, ay, az = (polyder(p) for p in (dx, dy, dz))
        acc = (polyval(ax, t), polyval(ay, t), polyval(az, t))
        # Yaw rate about the body z axis: the yaw derivative times the thrust direction's z.
        thrust = (acc[0], acc[1], acc[2] + GRAVITY_MPS2)
        zb = thrust[2] / (math.sqrt(sum(c * c for c in thrust)) or 1.0)
        return TrajEval(
            (polyval(self.x, t), polyval(self.y, t), polyval(self.z, t)),
            (polyval(dx, t), polyval(dy, t), polyval(dz, t)),
            acc,
            polyval(self.yaw, t),
            zb * polyval(dyaw, t),
        )


class Trajectory(Protocol):
    def eval(self, t_s: float) -> TrajEval: ...

    def finished(self, t_s: float) -> bool: ...


def _transform(ev: TrajEval, shift: Vec, shift_yaw_rad: float) -> TrajEval:
    """Rotate about z by the yaw shift, then translate (planner relative starts)."""
    c, s = math.cos(shift_yaw_rad), math.sin(shift_yaw_rad)

    def rot(v: Vec) -> Vec:
        return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

    p = rot(ev.pos)
    return TrajEval(
        (p[0] + shift[0], p[1] + shift[1], p[2] + shift[2]),
        rot(ev.vel),
        rot(ev.acc),
        ev.yaw_rad + shift_yaw_rad,
        ev.yaw_rate_rps,
    )


class Piecewise:
    """Pieces played from ``t_begin_s``; stretched by ``timescale``; maybe reversed."""

    def __init__(
        self,
        pieces: list[Piece],
        t_begin_s: float,
        timescale: float = 1.0,
        reversed_: bool = False,
    ):
        if not pieces:
            raise ValueError("a trajectory needs at least one piece")
        self.pieces = pieces
        self.t_begin_s = t_begin_s
        self.timescale = timescale
        self.reversed = reversed_
        self.shift: Vec = (0.0, 0.0, 0.0)
        self.shift_yaw_rad = 0.0

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.pieces) * self.timescale

    def finished(self, t_s: float) -> bool:
        return lasted(t_s, self.t_begin_s, self.duration_s)

    def eval(self, t_s: float) -> TrajEval:
        t = t_s - self.t_begin_s
        order = reversed(self.pieces) if self.reversed else iter(self.pieces)
        for piece in order:
            span = piece.duration_s * self.timescale
            if t <= span:
                if self.reversed:
                    # The piece played backwards: p(span - t) through p(-t) shifted by span.
                    p = piece.transformed(self.timescale, reverse=True)
                    ev = p.eval(t - span)
                    return _transform(ev, self.shift, 0.0)
                return _transform(
                    piece.transformed(self.timescale).eval(t), self.shift, self.shift_yaw_rad
                )
            t -= span
        if self.reversed:  # ended: hold the first piece's start
            return _transform(self.pieces[0].eval(0.0), self.shift, 0.0).stopped()
        last = self.pieces[-1]
        return _transform(last.eval(last.duration_s), self.shift, self.shift_yaw_rad).stopped()

    def start_relative(self, start: Vec, start_yaw_rad: float | None) -> None:
        """Shift so the trajectory starts at ``start`` (and turns it to ``start_yaw_rad``).

        As the firmware, the translation is computed before the rotation, so a rotated
        trajectory starts at ``start`` only if its own start is at the origin.
        """
        self.shift, self.shift_yaw_rad = (0.0, 0.0, 0.0), 0.0
        first = self.eval(self.t_begin_s)
        self.shift = (start[0] - first.pos[0], start[1] - first.pos[1], start[2] - first.pos[2])
        if start_yaw_rad is not None:
            self.shift_yaw_rad = _shortest_rad(_normalize_rad(first.yaw_rad), start_yaw_rad)


STORAGE_POINTS = (0, 1, 3, 7)  # control points stored per axis for storage types 0..3
DISTANCE_SCALE = 1000.0  # mm
ANGLE_SCALE = 1800.0 / math.pi  # tenths of a degree per radian


class Compressed:
    """A compressed trajectory read from the trajectory memory at ``offset``."""

    MAX_PIECES = 1000

    def __init__(self, memory: bytes, offset: int, t_begin_s: float):
        self.t_begin_s = t_begin_s
        self.shift: Vec = (0.0, 0.0, 0.0)
        x, y, z, yaw = struct.unpack_from("<hhhh", memory, offset)
        start = TrajEval(
            (x / DISTANCE_SCALE, y / DISTANCE_SCALE, z / DISTANCE_SCALE),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            yaw / ANGLE_SCALE,
            0.0,
        )
        self.pieces: list[Piece] = []
        ptr, prev = offset + 8, start
        while len(self.pieces) < self.MAX_PIECES and ptr + 3 <= len(memory):
            types, duration_ms = struct.unpack_from("<BH", memory, ptr)
            if duration_ms == 0:
                break
            ptr += 3
            T = duration_ms / 1000.0
            polys = []
            starts = (prev.pos[0], prev.pos[1], prev.pos[2], prev.yaw_rad)
            for axis in range(4):
                count = STORAGE_POINTS[(types >> (2 * axis)) & 0x03]
                scale = ANGLE_SCALE if axis == 3 else DISTANCE_SCALE
                values = struct.unpack_from(f"<{count}h", memory, ptr) if count else ()
                ptr += 2 * count
                polys.append(bezier(T, [starts[axis], *(v / scale for v in values)]))
            piece = Piece(T, polys[0], polys[1], polys[2], polys[3])
            self.pieces.append(piece)
            prev = piece.eval(T)
        self._start = start

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.pieces)

    def finished(self, t_s: float) -> bool:
        return lasted(t_s, self.t_begin_s, self.duration_s)

    def eval(self, t_s: float) -> TrajEval:
        t = t_s - self.t_begin_s
        for piece in self.pieces:
            if t < piece.duration_s:
                return _transform(piece.eval(max(t, 0.0)), self.shift, 0.0)
            t -= piece.duration_s
        if not self.pieces:
            return _transform(self._start, self.shift, 0.0)
        last = self.pieces[-1]
        return _transform(last.eval(last.duration_s), self.shift, 0.0)

    def start_relative(self, start: Vec) -> None:
        self.shift = (0.0, 0.0, 0.0)
        first = self.eval(self.t_begin_s)
        self.shift = (start[0] - first.pos[0], start[1] - first.pos[1], start[2] - first.pos[2])


def plan_to(
    t_begin_s: float,
    duration_s: float,
    start: TrajEval,
    goal: Vec,
    goal_yaw_rad: float,
    end_vel: Vec = (0.0, 0.0, 0.0),
    end_yaw_rate_rps: float = 0.0,
) -> Piecewise:
    """One degree-7 piece from ``start`` to ``goal`` (the shortest way round in yaw)."""
    yaw0 = _normalize_rad(start.yaw_rad)
    yaw1 = yaw0 + _shortest_rad(yaw0, _normalize_rad(goal_yaw_rad))
    polys = [
        poly7_nojerk(duration_s, p0, v0, a0, p1, v1, 0.0)
        for p0, v0, a0, p1, v1 in zip(start.pos, start.vel, start.acc, goal, end_vel)
    ]
    yaw = poly7_nojerk(duration_s, yaw0, start.yaw_rate_rps, 0.0, yaw1, end_yaw_rate_rps, 0.0)
    return Piecewise([Piece(max(duration_s, 0.0), polys[0], polys[1], polys[2], yaw)], t_begin_s)


def plan_spiral(
    t_begin_s: float,
    start: TrajEval,
    *,
    sideways: bool,
    clockwise: bool,
    angle_rad: float,
    radius0_m: float,
    radius_f_m: float,
    ascent_m: float,
    duration_s: float,
) -> Piecewise:
    """The HL commander's spiral (planner.c): an arc of ``angle_rad`` (at most one turn) about a
    centre beside the current setpoint, the radius changing linearly from ``radius0_m`` to
    ``radius_f_m`` and the height by ``ascent_m``, the yaw turning with it: nose first, or
    ``sideways`` (the nose towards the centre when turning clockwise, away from it otherwise).

    As the firmware, only the two ends are exact: one degree-7 piece joins the spiral's
    position, velocity and acceleration at the start (the current setpoint's position and yaw;
    its velocity is the spiral's, not the setpoint's) to those at the end.
    """
    angle_rad = max(-2 * math.pi, min(2 * math.pi, angle_rad))
    r0, rf = max(0.0, radius0_m), max(0.0, radius_f_m)
    sense = 1.0 if clockwise else -1.0
    omega = -sense * angle_rad / duration_s  # yaw (and radial angle) rate
    dr = (rf - r0) / duration_s
    dz = ascent_m / duration_s
    yaw0 = _normalize_rad(start.yaw_rad)
    yaw_f = yaw0 + omega * duration_s
    # The drone sits at sense * r * e(yaw) from the centre: e points 90 degrees left of the
    # nose when flying nose first, straight behind it when flying sideways.
    offset = math.pi if sideways else math.pi / 2

    def kinematics(r: float, yaw: float) -> tuple[Vec, Vec, Vec]:
        e = (math.cos(yaw + offset), math.sin(yaw + offset))
        n = (-e[1], e[0])  # de/dyaw
        rel = (sense * r * e[0], sense * r * e[1], 0.0)
        vel = (sense * (dr * e[0] + r * omega * n[0]), sense * (dr * e[1] + r * omega * n[1]), dz)
        acc = (
            sense * (2 * dr * omega * n[0] - r * omega**2 * e[0]),
            sense * (2 * dr * omega * n[1] - r * omega**2 * e[1]),
            0.0,
        )
        return rel, vel, acc

    rel0, vel0, acc0 = kinematics(r0, yaw0)
    rel_f, vel_f, acc_f = kinematics(rf, yaw_f)
    centre = (start.pos[0] - rel0[0], start.pos[1] - rel0[1], start.pos[2])
    end = (centre[0] + rel_f[0], centre[1] + rel_f[1], start.pos[2] + ascent_m)
    polys = [
        poly7_nojerk(duration_s, p0, v0, a0, p1, v1, a1)
        for p0, v0, a0, p1, v1, a1 in zip(start.pos, vel0, acc0, end, vel_f, acc_f)
    ]
    yaw = poly7_nojerk(duration_s, yaw0, omega, 0.0, yaw_f, omega, 0.0)
    return Piecewise([Piece(duration_s, polys[0], polys[1], polys[2], yaw)], t_begin_s)


def at_rest(pos: Vec, yaw_rad: float, vel: Vec = (0.0, 0.0, 0.0)) -> TrajEval:
    return TrajEval(pos, vel, (0.0, 0.0, 0.0), yaw_rad, 0.0)


def _normalize_rad(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _shortest_rad(start: float, goal: float) -> float:
    return _normalize_rad(goal - start)
