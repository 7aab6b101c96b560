"""Rendered board views through a known lens, for the calibration tests and benchmark."""

from __future__ import annotations

import numpy as np

from groundstation.vision.board import BoardSpec
from groundstation.vision.board_render import BoardPose, render_board
from groundstation.vision.calibration import CameraCalibration

#: A moderate wide-angle lens in OpenCV's standard model (plumb_bob), 640x480.
PINHOLE_LENS = CameraCalibration(
    np.array([[420.0, 0.0, 322.5], [0.0, 421.5, 238.2], [0.0, 0.0, 1.0]]),
    np.array([-0.28, 0.09, 0.0005, -0.0003, -0.012]),
    640,
    480,
    "pinhole",
)

#: (tilt about the board's x axis, about its y axis) in degrees: level and the four ways.
TILTS = ((0, 0), (-32, 0), (32, 0), (0, -32), (0, 32))


def board_views(
    lens: CameraCalibration,
    board: BoardSpec,
    *,
    seed: int = 5,
    per_cell: int = 3,
    distance_m: float = 0.30,
    blur_sigma_px: float = 0.6,
    noise_sigma: float = 1.5,
    cols: int = 4,
    rows: int = 3,
) -> list[np.ndarray]:
    """Views with the board centred on each cell of a cols x rows grid, cycling through TILTS."""
    rng = np.random.default_rng(seed)
    w, h = lens.size
    out = []
    n = 0
    for r in range(rows):
        for c in range(cols):
            u = (c + 0.5) / cols * w
            v = (r + 0.5) / rows * h
            ray = lens.pixel_rays(np.array([[u, v]]))[0]
            for _ in range(per_cell):
                tx, ty = TILTS[n % len(TILTS)]
                n += 1
                pose = BoardPose.looking_at(
                    board,
                    ray,
                    distance_m * float(rng.uniform(0.9, 1.15)),
                    tx + float(rng.normal(0, 3)),
                    ty + float(rng.normal(0, 3)),
                    float(rng.normal(0, 8)),
                )
                out.append(
                    render_board(
                        lens,
                        board,
                        pose,
                        rng=rng,
                        noise_sigma=noise_sigma,
                        blur_sigma_px=blur_sigma_px,
                    )
                )
    return out
