"""What lossless frame storage costs: size, encode time and a byte-exact check per codec.

    python benchmarks/frame_storage.py [--frames 40] [--noise 2.0]

Frames come from the simulator's renderer (the shipped 110 deg lens, the default target along
an ascent from 1.2 m to 0.2 m below it, sensor noise ``--noise`` grey levels), as the grey
frames the simulated camera gives and as BGR frames of a colour camera (independent noise per
channel). Every codec's output is decoded again and compared byte for byte with the input:
"exact" is that comparison, not the codec's name. Codecs OpenCV or PyAV (``pip install av``,
the ``bench`` extra) does not have here are listed as unavailable.

The floor for any lossless codec is the entropy of the sensor noise itself,
0.5 log2(2 pi e sigma^2) bits per pixel (about 3.05 bits at sigma 2), printed as "noise floor".
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.frames import Pose, ceiling_target_pose
from groundstation.profile import load_profile
from groundstation.vision.calibration import load_calibration
from groundstation.vision.render import SyntheticCamera
from groundstation.vision.target import NestedTarget


def make_frames(n: int, noise: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    profile = load_profile()
    cal = load_calibration(profile.calibration_path)
    camera = SyntheticCamera(cal, NestedTarget.from_settings(profile.target), seed=1)
    target = ceiling_target_pose(0.0, 0.0, 2.0, 15.0)
    rng = np.random.default_rng(3)
    grey, bgr = [], []
    for i in range(n):
        k = i / max(1, n - 1)
        drone = Pose.from_xyz_rpy(0.1 * (1 - k), -0.05, 0.8 + 1.0 * k, 2.0, -1.0, 20.0 * k)
        grey.append(camera.render(drone, target, rng=rng, noise_sigma=noise))
        ideal = camera.render(drone, target, rng=rng, noise_sigma=0.0).astype(np.float32)
        tint = np.stack([ideal * 0.95, ideal, ideal * 1.05], axis=2)
        noisy = tint + rng.normal(0.0, noise, tint.shape).astype(np.float32)
        bgr.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    return grey, bgr


Codec = tuple[Callable[[list[np.ndarray]], list[bytes]], Callable[[list[bytes], np.ndarray], list]]


def image_codec(ext: str, params: list[int]) -> Codec:
    def enc(frames):
        return [cv2.imencode(ext, f, params)[1].tobytes() for f in frames]

    def dec(blobs, like):
        out = []
        for b in blobs:
            img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
            if like.ndim == 2 and img is not None and img.ndim == 3:
                img = img[:, :, 0] if np.ptp(img.astype(int), axis=2).max() == 0 else img
            out.append(img)
        return out

    return enc, dec


def pyav_codec(name: str, pix_fmt: str, options: dict[str, str]) -> Codec | None:
    try:
        import av
    except ImportError:
        return None
    if name not in av.codecs_available:
        return None
    state: dict[str, object] = {}

    def enc(frames):
        h, w = frames[0].shape[:2]
        cc = av.CodecContext.create(name, "w")
        cc.width, cc.height, cc.pix_fmt = w, h, pix_fmt
        cc.time_base = Fraction(1, 30)
        cc.options = dict(options)
        fmt = "gray" if frames[0].ndim == 2 else "bgr24"
        blobs: list[bytes] = []
        for i, f in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(f, format=fmt)
            vf.pts = i
            blobs += [bytes(p) for p in cc.encode(vf)]
        blobs += [bytes(p) for p in cc.encode(None)]
        state.update(extradata=cc.extradata, size=(w, h), fmt=fmt)
        return blobs

    def dec(blobs, like):
        dc = av.CodecContext.create(name, "r")
        dc.width, dc.height = state["size"]
        if state["extradata"]:
            dc.extradata = state["extradata"]
        out = []
        for b in blobs:
            out += [f.to_ndarray(format=state["fmt"]) for f in dc.decode(av.Packet(b))]
        with contextlib.suppress(Exception):  # intra-only decoders have nothing to flush
            out += [f.to_ndarray(format=state["fmt"]) for f in dc.decode(None)]
        return out

    return enc, dec


def opencv_writer_codec(fourcc: str, ext: str) -> Codec:
    """OpenCV's VideoWriter: what comes back after its own colour conversions."""
    state: dict[str, object] = {}

    def enc(frames):
        h, w = frames[0].shape[:2]
        path = Path(tempfile.mkdtemp()) / f"frames{ext}"
        is_color = frames[0].ndim == 3
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 30.0, (w, h), is_color)
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write {fourcc} {ext}")
        for f in frames:
            writer.write(f)
        writer.release()
        state["path"] = path
        return [path.read_bytes()]

    def dec(blobs, like):
        cap = cv2.VideoCapture(str(state["path"]))
        out = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if like.ndim == 2 and img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            out.append(img)
        cap.release()
        return out

    return enc, dec


def measure(name: str, codec: Codec | None, frames: list[np.ndarray]) -> str:
    if codec is None:
        return f"| {name} | unavailable | | |"
    enc, dec = codec
    try:
        t0 = time.perf_counter()
        blobs = enc(frames)
        ms = (time.perf_counter() - t0) / len(frames) * 1e3
        decoded = dec(blobs, frames[0])
    except Exception as exc:  # noqa: BLE001 - a codec this build cannot run is reported, not fatal
        return f"| {name} | failed: {str(exc).splitlines()[0][:60]} | | |"
    exact = len(decoded) == len(frames) and all(
        d is not None and d.shape == f.shape and np.array_equal(d, f)
        for d, f in zip(decoded, frames)
    )
    kb = sum(len(b) for b in blobs) / len(frames) / 1e3
    return f"| {name} | {kb:.1f} | {ms:.1f} | {'yes' if exact else 'NO'} |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--noise", type=float, default=2.0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    grey, bgr = make_frames(args.frames, args.noise)
    floor = 0.5 * math.log2(2 * math.pi * math.e * args.noise**2) if args.noise > 0 else 0.0
    px = grey[0].size
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}")
    print(
        f"{len(grey)} frames 640x480, noise sigma {args.noise:g}: noise floor {floor:.2f} bit/px "
        f"= {floor * px / 8e3:.0f} kB grey, {3 * floor * px / 8e3:.0f} kB BGR"
    )
    png1 = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    rows = [
        ("PNG level 1 RLE (the logbook's)", lambda: image_codec(".png", png1)),
        ("PNG level 6", lambda: image_codec(".png", [cv2.IMWRITE_PNG_COMPRESSION, 6])),
        ("PNG level 9", lambda: image_codec(".png", [cv2.IMWRITE_PNG_COMPRESSION, 9])),
        ("WebP lossless (OpenCV)", lambda: image_codec(".webp", [cv2.IMWRITE_WEBP_QUALITY, 101])),
        ("JPEG 2000 (OpenCV default)", lambda: image_codec(".jp2", [])),
        ("TIFF (OpenCV default)", lambda: image_codec(".tiff", [])),
        ("FFV1 via OpenCV VideoWriter (.mkv)", lambda: opencv_writer_codec("FFV1", ".mkv")),
        ("FFV1 via OpenCV VideoWriter (.avi)", lambda: opencv_writer_codec("FFV1", ".avi")),
    ]
    av_rows = {
        "FFV1 (PyAV, range coder)": ("ffv1", {"coder": "1", "context": "0", "g": "1"}),
        "FFV1 (PyAV, Golomb)": ("ffv1", {"coder": "0", "g": "1"}),
        "JPEG-LS (PyAV)": ("jpegls", {}),
        "x264 lossless qp 0 (PyAV)": ("libx264", {"qp": "0", "preset": "ultrafast"}),
    }
    for label, frames, pix in (("grey", grey, "gray"), ("BGR", bgr, "bgr0")):
        print(
            f"\n{label} frames\n\n| codec | kB / frame | encode ms / frame | exact |\n|---|---|---|---|"
        )
        for name, make in rows:
            print(measure(name, make(), frames), flush=True)
        for name, (codec, opts) in av_rows.items():
            fmt = pix
            if codec == "jpegls" and label == "BGR":
                fmt = "bgr24"
            if codec == "libx264" and label == "BGR":
                codec, fmt = "libx264rgb", "bgr24"
            print(measure(name, pyav_codec(codec, fmt, opts), frames), flush=True)


if __name__ == "__main__":
    main()
