"""``groundstation estimate IMAGE...``: the drone-to-target error seen in still images.

Each image is processed on its own (no tracking between images) with the profile's target,
camera calibration, mount, gear position and merge weights. With ``--json`` one JSON object
is printed per image, one per line; otherwise one readable line. A bad image never stops
the run: it gets ``"error": null`` and a ``"problem"``. Exit status: 0 if at least one image
could be processed (read, and of the calibrated size, whether or not the target was in it),
1 if none could, 2 for a profile or calibration that cannot be used.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

NAME = "estimate"
HELP = "Detect the perching target in images and print the drone-to-target error."

_EPILOG = """\
output (--json): one object per image and line:
  {"image", "markers": [{"marker", "dictionary", "id", "corners_px", "rvec", "tvec_m",
   "reprojection_error_px", "vision_tilt_deg", "error"}], "stage", "error": {"x_cm",
   "y_cm", "z_cm", "psi_deg"}, "attitude_deg", "problem", "rejected"}
  rvec/tvec_m: OpenCV's pose of each marker in the camera frame; stage 1 = large marker
  only, 2 = both (merged with the profile's estimation.weights), 3 = small only, null =
  none; error: the merged, unfiltered error (docs/frames.md); problem: why there is none.
exit status: 0 if at least one image was processed, 1 if none could be, 2 for a bad
profile or calibration. Negative attitudes need '=': --attitude-deg=-3,2.5
"""


def _attitude(text: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        roll, pitch = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected ROLL,PITCH in degrees (e.g. 2.5,-1), got {text!r}"
        ) from None
    for name, value in (("roll", roll), ("pitch", pitch)):
        if not (math.isfinite(value) and -90.0 < value < 90.0):
            raise argparse.ArgumentTypeError(
                f"{name} {value} deg is not a finite angle between -90 and 90 ({text!r})"
            )
    return roll, pitch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = _EPILOG
    parser.add_argument("images", nargs="+", type=Path, metavar="IMAGE", help="Image files.")
    parser.add_argument(
        "--profile", type=Path, help="TOML profile, or a shipped profile's name (default: default)."
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        metavar="FILE.yaml",
        help="Camera calibration (OpenCV FileStorage or ROS YAML); overrides the profile's.",
    )
    parser.add_argument(
        "--attitude-deg",
        type=_attitude,
        default=(0.0, 0.0),
        metavar="ROLL,PITCH",
        help="The drone's roll and pitch when the image was taken (default: level).",
    )
    parser.add_argument("--json", action="store_true", help="One JSON object per image.")


def _floats(values: Any, digits: int) -> Any:
    """A numpy array (corners, rvec, tvec) as rounded nested lists for JSON."""
    return values.astype(float).round(digits).tolist()


def _error_dict(error: Any) -> dict[str, float] | None:
    if error is None:
        return None
    return {k: round(float(v), 4) for k, v in error.as_dict().items()}


def run(args: argparse.Namespace) -> int:
    # Imported here, not at the top, so that `groundstation --help` stays fast (the CLI imports
    # every command module to build its parser).
    import cv2

    from groundstation import records
    from groundstation.assembly import build_perception
    from groundstation.estimation.merge import merge_pair
    from groundstation.profile import ProfileError, load_profile
    from groundstation.vision.calibration import CalibrationError, load_calibration

    try:
        profile = load_profile(args.profile)
        calibration = load_calibration(args.calibration or profile.calibration_path)
        perception = build_perception(profile, calibration)
    except (ProfileError, CalibrationError) as exc:
        print(f"groundstation estimate: {exc}", file=sys.stderr)
        return 2
    large = perception.target.large.name
    small = perception.target.small.name if perception.target.small is not None else None
    roll, pitch = args.attitude_deg
    processed = 0
    for index, path in enumerate(args.images):
        result: dict[str, Any] = {
            "image": str(path),
            "markers": [],
            "stage": None,
            "error": None,
            "attitude_deg": [roll, pitch],
            "problem": None,
            "rejected": [],
        }
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
        if image is None:
            result["problem"] = (
                "cannot read image: file not found"
                if not path.exists()
                else "cannot read image: not an image file OpenCV can decode"
            )
        else:
            perception.reset()
            try:
                detections = perception.process(
                    records.Frame(image=image, capture_time_s=0.0, index=index, source=str(path)),
                    roll,
                    pitch,
                )
            except CalibrationError as exc:
                result["problem"] = str(exc)
            else:
                processed += 1
                by_name = detections.by_marker()
                for m in detections.measurements:
                    result["markers"].append(
                        {
                            "marker": m.marker,
                            "dictionary": m.dictionary,
                            "id": m.id,
                            "corners_px": _floats(m.corners_px, 3),
                            "rvec": _floats(m.rvec, 6),
                            "tvec_m": _floats(m.tvec_m, 6),
                            "reprojection_error_px": round(float(m.reprojection_error_px), 4),
                            "vision_tilt_deg": round(float(m.vision_tilt_deg), 3),
                            "error": _error_dict(m.error),
                        }
                    )
                stage, merged = merge_pair(
                    by_name[large].error if large in by_name else None,
                    by_name[small].error if small and small in by_name else None,
                    profile.estimation.weights,
                )
                result["stage"] = stage
                result["error"] = _error_dict(merged)
                result["rejected"] = list(perception.last_problems)
                if merged is None:
                    detail = "; ".join(perception.last_problems)
                    result["problem"] = "target not found" + (f" ({detail})" if detail else "")
        if args.json:
            print(json.dumps(result), flush=True)
        else:
            print(_line(result), flush=True)
    return 0 if processed else 1


def _line(result: dict[str, Any]) -> str:
    if result["error"] is None:
        return f"{result['image']}: {result['problem']}"
    e = result["error"]
    markers = ", ".join(
        f"{m['marker']} reproj {m['reprojection_error_px']:.2f} px tilt {m['vision_tilt_deg']:.1f} deg"
        for m in result["markers"]
    )
    return (
        f"{result['image']}: stage {result['stage']}  x {e['x_cm']:+.2f} cm  y {e['y_cm']:+.2f} cm  "
        f"z {e['z_cm']:+.2f} cm  psi {e['psi_deg']:+.1f} deg  ({markers})"
    )
