"""``groundstation calibrate [SOURCE]``: calibrate the camera from views of a board.

SOURCE is what ``camera.source`` takes (a device, a video file, an image folder); without it
the profile's ``camera.source``. Every frame is judged (board found, sharp, not a duplicate)
and the coverage printed as it grows; a live camera stops once the set is complete (or at
Ctrl+C), a file or folder at its end. Exit status: 0 calibrated and written, 1 the views are not
enough (what is missing is printed), 2 bad arguments or an unreadable source.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from groundstation.vision.board import BoardSpec
    from groundstation.vision.calibrate import CalibrationResult

NAME = "calibrate"
HELP = (
    "Calibrate the camera from a ChArUco board or chessboard (live camera, video or folder) "
    "and write OpenCV / ROS calibration YAML; --board-out prints the board."
)

EXIT_OK, EXIT_NOT_ENOUGH, EXIT_USAGE = 0, 1, 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source",
        nargs="?",
        metavar="SOURCE",
        help="camera device (0, /dev/video0), video file or image folder "
        "(default: the profile's camera.source)",
    )
    parser.add_argument("--profile", type=Path, help="profile for camera.source and frame size")
    parser.add_argument(
        "--model",
        choices=("pinhole", "fisheye"),
        default="fisheye",
        help="lens model (default fisheye: FPV lenses are wide; pinhole = OpenCV's standard)",
    )
    parser.add_argument("--out", type=Path, help="write the OpenCV FileStorage YAML here")
    parser.add_argument("--ros-out", type=Path, help="also write ROS camera_info YAML here")
    parser.add_argument("--json", type=Path, help="write the report (fit, coverage) as JSON")
    board = parser.add_argument_group("board")
    board.add_argument("--board", choices=("charuco", "chessboard"), default="charuco")
    board.add_argument("--squares", default="8x6", metavar="XxY", help="squares across x down")
    board.add_argument("--square-mm", type=float, default=24.0, help="measured square side")
    board.add_argument("--marker-mm", type=float, default=17.0, help="ChArUco marker side")
    board.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco marker dictionary")
    board.add_argument(
        "--board-out",
        type=Path,
        metavar="FILE",
        help="write the board (.pdf or .png) at true size and exit",
    )
    board.add_argument("--page", default="A4", help="paper size for --board-out (default A4)")
    views = parser.add_argument_group("views")
    views.add_argument("--min-views", type=int, default=15, help="views needed (default 15)")
    views.add_argument(
        "--max-blur-px",
        type=float,
        default=1.0,
        help="reject views whose board edges are blurrier than this (Gaussian sigma, px)",
    )
    views.add_argument(
        "--max-views", type=int, default=60, help="a live camera stops at this many views"
    )
    views.add_argument("--quiet", action="store_true", help="no per-frame lines")


def _board(args: argparse.Namespace) -> BoardSpec:
    # Deferred: the CLI imports every command module to build its parser; `--help` stays fast.
    from groundstation.vision.board import BoardError, BoardSpec

    try:
        sx, sy = (int(v) for v in args.squares.lower().split("x"))
    except ValueError:
        raise BoardError(f"--squares {args.squares!r}: expected XxY, e.g. 8x6") from None
    return BoardSpec(
        kind=args.board,
        squares_x=sx,
        squares_y=sy,
        square_m=args.square_mm / 1000.0,
        marker_m=args.marker_mm / 1000.0,
        dictionary=args.dictionary,
    )


def run(args: argparse.Namespace) -> int:
    # Deferred: the CLI imports every command module to build its parser; `--help` stays fast.
    from groundstation.vision.board import BoardError
    from groundstation.vision.printable import PrintError, write_board

    try:
        board = _board(args)
    except BoardError as exc:
        print(f"groundstation calibrate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.board_out is not None:
        try:
            sheet = write_board(args.board_out, board, page=args.page)
        except (PrintError, OSError) as exc:
            print(f"groundstation calibrate: {exc}", file=sys.stderr)
            return EXIT_USAGE
        w, h = sheet.page_mm
        print(f"wrote {args.board_out}: {board.describe()} on {sheet.page_name} ({w:g} x {h:g} mm)")
        print("Print at 100 % (actual size), check the 100 mm bar, measure one square.")
        return EXIT_OK
    import asyncio

    try:
        return asyncio.run(_calibrate(args, board))
    except KeyboardInterrupt:  # pragma: no cover - the live loop handles Ctrl+C itself
        return 130


async def _calibrate(args: argparse.Namespace, board: BoardSpec) -> int:
    # Deferred: the CLI imports every command module to build its parser; `--help` stays fast.
    import asyncio
    import json

    from groundstation.profile import ProfileError, load_profile
    from groundstation.video.capture import open_source
    from groundstation.video.source import FrameSourceError
    from groundstation.vision.calibrate import (
        CalibrationRunError,
        CalibrationSession,
        Requirements,
        calibrate_views,
    )

    source_spec = args.source
    if source_spec is None:
        try:
            source_spec = load_profile(args.profile).camera.source
        except ProfileError as exc:
            print(exc, file=sys.stderr)
            return EXIT_USAGE
    if str(source_spec).strip() == "sim":
        print(
            "groundstation calibrate: camera.source is the simulator's camera (its lens is "
            "known); give a device, video file or image folder",
            file=sys.stderr,
        )
        return EXIT_USAGE
    live = str(source_spec).isdigit() or str(source_spec).startswith("/dev/")
    try:
        options: dict[str, Any] = {} if live else {"realtime": False}
        source = open_source(str(source_spec), None, **options)
        await source.__aenter__()
    except (FrameSourceError, ValueError) as exc:
        print(f"groundstation calibrate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    requirements = Requirements(min_views=args.min_views, max_blur_px=args.max_blur_px)
    session: CalibrationSession | None = None
    frames = 0
    try:
        last = 0
        while True:
            try:
                frame = await source.next_frame(last)
            except EOFError:
                break
            except FrameSourceError as exc:
                print(f"groundstation calibrate: {exc}", file=sys.stderr)
                return EXIT_USAGE
            last = frame.index
            frames += 1
            gray = _gray(frame.image)
            if session is None:
                session = CalibrationSession(board, (gray.shape[1], gray.shape[0]), requirements)
            verdict, why = await asyncio.to_thread(session.add, gray, f"frame {frame.index}")
            if not args.quiet and (verdict == "kept" or not live):
                print(f"frame {frame.index}: {verdict}: {why}")
            if verdict == "kept" and (live or not args.quiet):
                print(session.progress(), flush=True)
            if live and (
                (not session.missing() and len(session.views) >= args.min_views)
                or len(session.views) >= args.max_views
            ):
                break
    except (KeyboardInterrupt, asyncio.CancelledError):
        print("stopped: calibrating from the views so far", file=sys.stderr)
    finally:
        await source.__aexit__(None, None, None)
    if session is None:
        print(f"groundstation calibrate: {source_spec}: no frames", file=sys.stderr)
        return EXIT_NOT_ENOUGH
    print(f"{frames} frames read from {source_spec}")
    print(session.progress())
    missing = session.missing()
    report: dict[str, Any] = {
        "source": str(source_spec),
        "board": board.as_dict(),
        "frames": frames,
        "views_kept": len(session.views),
        "rejected": session.rejected,
        "tilted": session.tilt_counts(),
        "coverage": session.cell_hits.tolist(),
        "missing": missing,
    }
    status = EXIT_OK
    if missing:
        print("not enough to calibrate; still missing:")
        for item in missing:
            print(f"  - {item}")
        status = EXIT_NOT_ENOUGH
    else:
        try:
            result = calibrate_views([v.view for v in session.views], session.size, args.model)
        except CalibrationRunError as exc:
            print(f"calibration failed: {exc}", file=sys.stderr)
            status = EXIT_NOT_ENOUGH
        else:
            print(result.format())
            report["result"] = result.as_dict()
            status = _write(args, result, board)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return status


def _write(args: argparse.Namespace, result: CalibrationResult, board: BoardSpec) -> int:
    # Deferred: the CLI imports every command module to build its parser; `--help` stays fast.
    from datetime import datetime

    from groundstation.vision.calibration import save_calibration, save_ros_calibration

    out = args.out or Path(
        f"calibration_{result.calibration.width_px}x"
        f"{result.calibration.height_px}_{result.calibration.model}.yaml"
    )
    extra = {
        "calibration_time": datetime.now().astimezone().isoformat(timespec="seconds"),
        "avg_reprojection_error": result.rms_px,
        "nr_of_frames": result.views,
        "board": board.describe(),
        "std_dev_fx_fy_cx_cy_k": [result.std_dev.get(k, float("nan")) for k in result.std_dev],
    }
    try:
        save_calibration(result.calibration, out, extra=extra)
        print(f"wrote {out} (OpenCV FileStorage; set camera.calibration to it in your profile)")
        if args.ros_out:
            save_ros_calibration(result.calibration, args.ros_out)
            print(f"wrote {args.ros_out} (ROS camera_info)")
    except OSError as exc:
        print(f"groundstation calibrate: cannot write: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def _gray(image: Any) -> Any:
    import cv2
    import numpy as np

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return np.ascontiguousarray(img)
