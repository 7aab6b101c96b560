"""``groundstation export RUN --mcap FILE`` (Foxglove) and ``--mp4 FILE`` (annotated video)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from groundstation.commands.logs import add_logs_dir_argument, open_run_arg

NAME = "export"
HELP = "Export a run to MCAP (opens in Foxglove) and/or an MP4 with the detections drawn."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "run", metavar="RUN", help="Run folder, its name, a unique prefix, or 'latest'."
    )
    parser.add_argument("--mcap", type=Path, metavar="FILE", help="Write an MCAP file here.")
    parser.add_argument(
        "--no-images",
        action="store_true",
        help="Leave the camera frames out of the MCAP (much smaller).",
    )
    parser.add_argument(
        "--mp4",
        type=Path,
        metavar="FILE",
        help="Write the recorded frames with the detections drawn as MP4.",
    )
    add_logs_dir_argument(parser)


def _export_mp4(log, path: Path) -> int:
    import cv2

    from groundstation.logbook.drawing import draw_detections
    from groundstation.records import FrameDetections

    detections = {d.frame_index: d for d in log.records(FrameDetections)}
    fps = log.profile.camera.frame_rate_hz if log.profile is not None else 30.0
    writer = None
    n = 0
    try:
        for frame in log.frames():
            canvas = draw_detections(frame.image, detections.get(frame.index))
            if writer is None:
                h, w = canvas.shape[:2]
                writer = cv2.VideoWriter(
                    str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h)
                )
                if not writer.isOpened():
                    raise OSError(f"{path}: OpenCV cannot open an mp4v writer")
            writer.write(canvas)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


def run(args: argparse.Namespace) -> int:
    from groundstation.logbook.reader import RunNotFoundError

    if args.mcap is None and args.mp4 is None:
        print("export: give --mcap FILE and/or --mp4 FILE", file=sys.stderr)
        return 2
    try:
        log = open_run_arg(args)
    except RunNotFoundError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.mcap is not None:
        from groundstation.logbook.export_mcap import export_mcap

        counts = export_mcap(log, args.mcap, images=not args.no_images)
        print(f"{args.mcap}: {sum(counts.values())} messages on {len(counts)} topics")
        for topic, n in sorted(counts.items()):
            print(f"  {topic:<32} {n}")
    if args.mp4 is not None:
        if not log.has_frames:
            print(
                f"{log.path}: no recorded frames (logbook.record_frames was off)", file=sys.stderr
            )
            return 2
        try:
            n = _export_mp4(log, args.mp4)
        except OSError as exc:
            print(exc, file=sys.stderr)
            return 2
        print(f"{args.mp4}: {n} frames")
    return 0
