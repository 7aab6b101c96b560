"""Fitting the stage-2 merge weights: the paper's LMS step as a tool.

Per axis the merged error is ``w * large + (1 - w) * small``, i.e. ``truth - small = w *
(large - small)`` plus noise: a one-tap linear filter whose weight the (normalised) LMS
algorithm adapts sample by sample, as in the paper. The closed-form least-squares answer of the
same problem is reported beside it as a check: LMS should converge to it. Heading differences
are wrapped, so pairs near +-180 deg fit like any other.

Inputs are paired raw per-marker errors and ground truth, from a CSV (documented in
docs/estimation.md; truth from the simulator or motion capture) or from flight logs
(``<run>/estimates.jsonl``, one estimate record per line). This module reads plain files only:
the command (``groundstation fit-weights``) opens run folders with the logbook and hands their
estimate records over (``read_inputs(..., run_records=...)``), so estimation never depends on
the logbook.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.errors import GroundStationError
from groundstation.estimation.settings import MergeWeights
from groundstation.frames import PoseError, wrap_deg_array

__all__ = [
    "AXES",
    "FitInputError",
    "FitResult",
    "PairedSamples",
    "fit_weights",
    "least_squares_weights",
    "lms_weights",
    "read_csv",
    "read_estimates_jsonl",
    "read_inputs",
    "residual_rms",
]

#: Axis names in PoseError order, and the CSV column suffixes that carry them.
AXES = ("x", "y", "z", "psi")
_SUFFIX = {"x": "x_cm", "y": "y_cm", "z": "z_cm", "psi": "psi_deg"}
_TRUTH_PREFIXES = ("truth", "mocap")


class FitInputError(GroundStationError, ValueError):
    """An input file that cannot be used for fitting; the message names the file and why."""


@dataclass(frozen=True)
class PairedSamples:
    """N frames where both markers were measured, with ground truth: (N, 4) arrays x,y,z,psi."""

    large: np.ndarray
    small: np.ndarray
    truth: np.ndarray

    def __post_init__(self) -> None:
        for name in ("large", "small", "truth"):
            a = getattr(self, name)
            if a.ndim != 2 or a.shape[1] != 4 or a.shape != self.large.shape:
                raise ValueError(f"PairedSamples.{name} must be (N, 4) like large, got {a.shape}")

    def __len__(self) -> int:
        return int(self.large.shape[0])

    @classmethod
    def concatenate(cls, parts: Iterable[PairedSamples]) -> PairedSamples:
        parts = list(parts)
        if not parts:
            return cls(np.zeros((0, 4)), np.zeros((0, 4)), np.zeros((0, 4)))
        return cls(
            np.concatenate([p.large for p in parts]),
            np.concatenate([p.small for p in parts]),
            np.concatenate([p.truth for p in parts]),
        )


def _regressors(samples: PairedSamples) -> tuple[np.ndarray, np.ndarray]:
    """``u = large - small`` and ``d = truth - small`` per axis, heading wrapped."""
    u = samples.large - samples.small
    d = samples.truth - samples.small
    u[:, 3] = wrap_deg_array(u[:, 3])
    d[:, 3] = wrap_deg_array(d[:, 3])
    return u, d


def least_squares_weights(samples: PairedSamples) -> np.ndarray:
    """Closed-form minimiser of sum((d - w u)^2) per axis, clipped to [0, 1]."""
    u, d = _regressors(samples)
    den = np.sum(u * u, axis=0)
    w = np.where(den > 0, np.sum(u * d, axis=0) / np.where(den > 0, den, 1.0), 0.5)
    return np.clip(w, 0.0, 1.0)


def lms_weights(
    samples: PairedSamples,
    step: float = 0.1,
    epochs: int = 10,
    initial: float = 0.5,
    seed: int = 0,
) -> np.ndarray:
    """LMS: ``w += mu_k * u * (d - w u) / P`` sample by sample over shuffled passes.

    ``P`` is the mean power of ``u`` (so ``step`` means the same for cm and degrees) and the
    step shrinks as ``mu_k = step / (1 + step k)`` after k samples, so the weight settles on the
    least-squares answer instead of wandering with the measurement noise. The weight is kept in
    [0, 1] (a convex blend of the two markers).
    """
    u, d = _regressors(samples)
    n = len(samples)
    w = np.full(4, float(initial))
    if n == 0:
        return w
    power = np.mean(u * u, axis=0)
    power = np.where(power > 0, power, 1.0)
    rng = np.random.default_rng(seed)
    k = 0
    for _ in range(max(1, epochs)):
        for i in rng.permutation(n):
            mu = step / (1.0 + step * k)
            k += 1
            w = w + mu * u[i] * (d[i] - w * u[i]) / power
            np.clip(w, 0.0, 1.0, out=w)
    return w


def residual_rms(samples: PairedSamples, weights: np.ndarray) -> np.ndarray:
    """RMS per axis of (merged - truth) with the large-marker weights ``weights`` (4,)."""
    if len(samples) == 0:
        return np.full(4, math.nan)
    u, d = _regressors(samples)
    r = d - np.asarray(weights, float)[None, :] * u
    r[:, 3] = wrap_deg_array(r[:, 3])
    rms: np.ndarray = np.sqrt(np.mean(r * r, axis=0))
    return rms


@dataclass(frozen=True)
class FitResult:
    samples: int
    lms: np.ndarray
    least_squares: np.ndarray
    paper: np.ndarray
    residual: dict[str, np.ndarray]  # "lms", "least_squares", "paper", "large_only", "small_only"

    def weights(self) -> MergeWeights:
        return MergeWeights(**{a: round(float(v), 4) for a, v in zip(AXES, self.lms)})

    def as_dict(self) -> dict[str, Any]:
        return {
            "samples": self.samples,
            "weights": {
                k: dict(zip(AXES, map(float, v)))
                for k, v in (
                    ("lms", self.lms),
                    ("least_squares", self.least_squares),
                    ("paper", self.paper),
                )
            },
            "residual_rms": {k: dict(zip(AXES, map(float, v))) for k, v in self.residual.items()},
        }

    def table(self) -> str:
        rows = [f"{'':22s}" + "".join(f"{a:>10s}" for a in ("x_cm", "y_cm", "z_cm", "psi_deg"))]
        for label, w in (
            ("weight LMS", self.lms),
            ("weight least squares", self.least_squares),
            ("weight paper", self.paper),
        ):
            rows.append(f"{label:22s}" + "".join(f"{v:10.3f}" for v in w))
        rows.append("residual RMS vs truth")
        for key, label in (
            ("lms", "  LMS weights"),
            ("least_squares", "  least squares"),
            ("paper", "  paper weights"),
            ("large_only", "  large marker only"),
            ("small_only", "  small marker only"),
        ):
            rows.append(f"{label:22s}" + "".join(f"{v:10.3f}" for v in self.residual[key]))
        return "\n".join(rows)


def fit_weights(
    samples: PairedSamples,
    paper: MergeWeights | None = None,
    step: float = 0.1,
    epochs: int = 10,
) -> FitResult:
    """LMS and least-squares weights with the residuals of every alternative."""
    if len(samples) < 2:
        raise FitInputError(
            f"need at least 2 frames with both markers and truth to fit weights, got {len(samples)}"
        )
    paper = paper or MergeWeights()
    w_paper = np.array([paper.x, paper.y, paper.z, paper.psi])
    w_lms = lms_weights(samples, step=step, epochs=epochs)
    w_ls = least_squares_weights(samples)
    residual = {
        "lms": residual_rms(samples, w_lms),
        "least_squares": residual_rms(samples, w_ls),
        "paper": residual_rms(samples, w_paper),
        "large_only": residual_rms(samples, np.ones(4)),
        "small_only": residual_rms(samples, np.zeros(4)),
    }
    return FitResult(len(samples), w_lms, w_ls, w_paper, residual)


# ---- readers -------------------------------------------------------------------------------


def _columns(prefix: str) -> list[str]:
    return [f"{prefix}_{_SUFFIX[a]}" for a in AXES]


def read_csv(path: Path, markers: tuple[str, str] = ("large", "small")) -> PairedSamples:
    """Rows with every large, small and truth column filled (other rows are skipped).

    Truth columns are ``truth_*`` (simulator) or ``mocap_*`` (motion capture, already in the
    error frame of docs/frames.md); lines starting with ``#`` are comments.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FitInputError(f"{path}: cannot read ({exc.strerror})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    header = [h.strip() for h in (reader.fieldnames or [])]
    reader.fieldnames = header
    truth_prefix = next((p for p in _TRUTH_PREFIXES if all(c in header for c in _columns(p))), None)
    needed = _columns(markers[0]) + _columns(markers[1])
    missing = [c for c in needed if c not in header]
    if truth_prefix is None:
        missing += [f"{_TRUTH_PREFIXES[0]}_* or {_TRUTH_PREFIXES[1]}_*"]
    if missing or truth_prefix is None:
        raise FitInputError(
            f"{path}: missing CSV column(s) {', '.join(missing)}; expected e.g. "
            f"{', '.join(needed[:4])}, ..., {', '.join(_columns('truth'))}"
        )
    cols = needed + _columns(truth_prefix)
    rows: list[list[float]] = []
    for lineno, row in enumerate(reader, start=2):
        cells = [(row.get(c) or "").strip() for c in cols]
        if any(c == "" or c.lower() in ("nan", "none", "null") for c in cells):
            continue
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            bad = next(c for c, v in zip(cols, cells) if not _is_float(v))
            raise FitInputError(
                f"{path}: data row {lineno}: column {bad} = {row.get(bad)!r} is not a number"
            ) from None
    a = np.array(rows, dtype=float).reshape(-1, 12)
    return PairedSamples(a[:, 0:4], a[:, 4:8], a[:, 8:12])


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _error_array(obj: Any) -> np.ndarray | None:
    """``{x_cm, y_cm, z_cm, psi_deg}`` (or a 4-list) to an array; None if absent/incomplete."""
    if obj is None:
        return None
    if isinstance(obj, dict):
        try:
            v = [obj[_SUFFIX[a]] for a in AXES]
        except KeyError:
            return None
    elif isinstance(obj, (list, tuple)) and len(obj) == 4:
        v = list(obj)
    else:
        return None
    if any(x is None for x in v):
        return None
    try:
        a = np.array([float(x) for x in v])
    except (TypeError, ValueError):
        return None
    return a if np.all(np.isfinite(a)) else None


def _estimate_payload(obj: Any) -> dict[str, Any] | None:
    """The estimate record inside a log line: bare, or wrapped as {kind/type, data/record}."""
    if not isinstance(obj, dict):
        return None
    kind = obj.get("kind", obj.get("type"))
    if kind is not None and str(kind).lower() not in ("estimate", "estimaterecord"):
        return None
    if "tracks" in obj:
        return obj
    for key in ("data", "record", "payload"):
        inner = obj.get(key)
        if isinstance(inner, dict) and "tracks" in inner:
            return inner
    return None


def samples_from_records(
    records: Iterable[Any], markers: tuple[str, str] = ("large", "small")
) -> PairedSamples:
    """Paired raw errors and truth from estimate records (dicts, or EstimateRecord objects)."""
    rows = []
    for rec in records:
        if not isinstance(rec, dict):
            rec = _record_to_dict(rec)
        payload = _estimate_payload(rec)
        if payload is None:
            continue
        tracks = payload.get("tracks") or {}
        truth = _error_array(payload.get("truth"))
        if truth is None or not isinstance(tracks, dict):
            continue
        raws = []
        for name in markers:
            t = tracks.get(name)
            raws.append(_error_array(t.get("raw")) if isinstance(t, dict) else None)
        if raws[0] is None or raws[1] is None:
            continue
        rows.append(np.concatenate([raws[0], raws[1], truth]))
    a = np.array(rows, dtype=float).reshape(-1, 12)
    return PairedSamples(a[:, 0:4], a[:, 4:8], a[:, 8:12])


def _record_to_dict(rec: Any) -> Any:
    """EstimateRecord (or similar dataclass) to the JSON-like dict the log would hold."""

    def conv(v: Any) -> Any:
        if isinstance(v, PoseError):
            return v.as_dict()
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if hasattr(v, "value") and isinstance(v.value, str):
            return v.value
        return v

    return conv(rec)


def _iter_jsonl(path: Path) -> Iterator[Any]:
    try:
        handle = path.open(encoding="utf-8", errors="replace")  # a bad byte spoils one line
    except OSError as exc:
        raise FitInputError(f"{path}: cannot read ({exc.strerror})") from None
    with handle:
        for line in handle:
            line = line.strip()
            if not line:
                continue
            try:
                yield json.loads(line)
            except (ValueError, RecursionError):
                # A torn last line of a crashed run, a foreign line, or one nested past what
                # the parser recurses into (a crafted file): skip it.
                continue


def read_estimates_jsonl(
    path: Path, markers: tuple[str, str] = ("large", "small")
) -> PairedSamples:
    """Paired samples from one ``estimates.jsonl`` (lines that are not estimates are skipped)."""
    return samples_from_records(_iter_jsonl(Path(path)), markers)


#: Reads a run folder's estimate records (the command passes the logbook's reader).
RunRecords = Callable[[Path], Iterable[Any]]


def _read_run(run: Path, markers: tuple[str, str], run_records: RunRecords | None) -> PairedSamples:
    """A run folder's samples: through ``run_records`` when given, else its estimates.jsonl."""
    if run_records is not None:
        try:
            samples = samples_from_records(run_records(run), markers)
        except (OSError, ValueError):  # a layout that reader does not know: read the JSONL
            samples = None
        if samples is not None and len(samples):
            return samples
    return read_estimates_jsonl(run / "estimates.jsonl", markers)


def read_inputs(
    paths: Iterable[Path],
    markers: tuple[str, str] = ("large", "small"),
    run_records: RunRecords | None = None,
) -> tuple[PairedSamples, list[tuple[Path, int]]]:
    """All paired samples from CSV files, JSONL files and run folders; per-source counts.

    A folder is searched for run folders (those holding ``estimates.jsonl``); each is read with
    ``run_records`` (a run folder -> its estimate records) when given, else line by line."""
    parts: list[PairedSamples] = []
    counts: list[tuple[Path, int]] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            runs = sorted({f.parent for f in p.glob("**/estimates.jsonl")})
            if not runs:
                raise FitInputError(f"{p}: no estimates.jsonl in this folder or below it")
            for run in runs:
                s = _read_run(run, markers, run_records)
                parts.append(s)
                counts.append((run, len(s)))
        elif p.is_file():
            if p.suffix.lower() == ".csv":
                s = read_csv(p, markers)
            elif p.suffix.lower() in (".jsonl", ".json", ".ndjson"):
                s = read_estimates_jsonl(p, markers)
            else:
                raise FitInputError(
                    f"{p}: unknown input type (expected .csv, .jsonl or a run folder)"
                )
            parts.append(s)
            counts.append((p, len(s)))
        else:
            raise FitInputError(f"{p}: no such file or folder")
    return PairedSamples.concatenate(parts), counts
