"""PNG figures of one run: the paper's raw-vs-filtered plot, stage, trajectory and phases.

Uses matplotlib's object API on the Agg canvas (no pyplot, no global state, no display), so
it runs headless and in threads. Times are seconds since the start of the run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from groundstation.errors import GroundStationError
from groundstation.logbook.reader import RunLog
from groundstation.logbook.series import (
    AXIS_LABELS,
    EstimateSeries,
    StateSeries,
    TruthSeries,
    estimate_series,
    state_series,
    truth_series,
)
from groundstation.records import DroneState, Event, PhaseChange

__all__ = ["FIGURES", "PlotError", "plot_run"]

RAW_COLOUR = "tab:blue"  # the paper's blue raw ArUco output
FILTERED_COLOUR = "tab:red"  # the paper's red Kalman estimate
TRUTH_COLOUR = "black"
COASTING_COLOUR = "#f5c26b"
LOST_COLOUR = "#bbbbbb"
STAGE_NAMES = {0: "no track", 1: "1: large", 2: "2: both", 3: "3: small"}

#: The figures written, in order; ``errors_<marker>`` is one figure per marker.
FIGURES = ("errors_<marker>", "merged", "stage", "trajectory", "phases")


class PlotError(GroundStationError, RuntimeError):
    """Nothing to plot (the message says what the run lacks)."""


@dataclass
class _RunData:
    t0_s: float
    t_end_s: float
    estimates: EstimateSeries
    states: StateSeries
    truth: TruthSeries
    phases: list[PhaseChange]
    events: list[Event]
    title: str


def _figure(
    width_in: float,
    height_in: float,
    *,
    left_in: float = 0.95,
    right_in: float = 0.3,
    top_in: float = 0.75,
    bottom_in: float = 1.0,
    hspace: float = 0.12,
    wspace: float = 0.2,
) -> Figure:
    """A figure with margins fixed in inches (room for the two-line title on top, the x label
    and the figure legend below). Constrained layout measured every tick label of every axes
    and was 40 % of the time of a plot."""
    fig = Figure(figsize=(width_in, height_in), dpi=110)
    fig.subplots_adjust(
        left=left_in / width_in,
        right=1.0 - right_in / width_in,
        top=1.0 - top_in / height_in,
        bottom=bottom_in / height_in,
        hspace=hspace,
        wspace=wspace,
    )
    return fig


def _figure_legend(fig: Figure, handles: list[Any], labels: list[str]) -> None:
    """The figure's legend, one row along its bottom edge (below the x label)."""
    fig.legend(
        handles,
        labels,
        loc="lower center",
        bbox_to_anchor=(0.5, 0.0),
        ncol=len(labels),
        frameon=False,
    )


def _load(run: RunLog) -> _RunData:
    estimates = estimate_series(run.records("estimates"))
    states = state_series(r for r in run.records("telemetry") if isinstance(r, DroneState))
    truth = truth_series(run.records("truth"))
    phases = list(run.records("phases"))
    events = list(run.records("events"))
    starts = [a[0] for a in (estimates.time_s, states.time_s, truth.time_s) if len(a)]
    ends = [a[-1] for a in (estimates.time_s, states.time_s, truth.time_s) if len(a)]
    starts += [p.time_s for p in phases[:1]]
    ends += [p.time_s for p in phases[-1:]] + [e.time_s for e in events[-1:]]
    if not starts:
        raise PlotError(f"{run.path}: no estimates, telemetry, truth or phases to plot")
    clock_start_s = run.meta.get("clock_start_s")
    t0 = float(clock_start_s) if clock_start_s is not None else min(starts)
    sim = " (simulated)" if run.simulated else ""
    outcome = (run.summary or {}).get("outcome") or "incomplete"
    return _RunData(
        t0, max(ends), estimates, states, truth, phases, events, f"{run.name}{sim}: {outcome}"
    )


def _spans(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """Time spans where ``mask`` holds, each widened by half a sample either side."""
    if not len(t):
        return []
    half = float(np.median(np.diff(t))) / 2 if len(t) > 1 else 0.0
    spans = []
    i = 0
    n = len(mask)
    while i < n:
        if mask[i]:
            j = i
            while j + 1 < n and mask[j + 1]:
                j += 1
            spans.append((t[i] - half, t[j] + half))
            i = j + 1
        else:
            i += 1
    return spans


def _shade(ax: Any, spans: list[tuple[float, float]], colour: str, label: str | None) -> None:
    """Full-height bands over ``spans``, as one collection (one ``axvspan`` per span cost
    seconds on a run with hundreds of coasting spans)."""
    if not spans:
        return
    bands = PolyCollection(
        [[(a, 0.0), (a, 1.0), (b, 1.0), (b, 0.0)] for a, b in spans],
        transform=ax.get_xaxis_transform(),
        facecolors=colour,
        alpha=0.45,
        linewidths=0,
        label=label,
    )
    ax.add_collection(bands, autolim=False)
    ax.update_datalim([(spans[0][0], 0.0), (spans[-1][1], 0.0)], updatey=False)
    ax.autoscale_view(scaley=False)


def _marker_figure(data: _RunData, name: str, out: Path) -> Path:
    """The paper's figure 6: raw vs filtered per axis, dropouts shaded (one marker)."""
    est = data.estimates
    m = est.markers[name]
    t = est.time_s - data.t0_s
    fig = _figure(11, 8.5)
    axes = fig.subplots(4, 1, sharex=True)
    coasting = _spans(m.status == 1, t)
    lost = _spans((m.status == 0) | (m.status == -1), t)
    for k, ax in enumerate(axes):
        _shade(ax, lost, LOST_COLOUR, "lost (no estimate)")
        _shade(ax, coasting, COASTING_COLOUR, "coasting (predicted)")
        if est.has_truth:
            ax.plot(t, est.truth[:, k], color=TRUTH_COLOUR, lw=1.0, ls="--", label="truth")
        ax.plot(t, m.raw[:, k], ".", color=RAW_COLOUR, ms=3, label="raw (ArUco)")
        ax.plot(t, m.filtered[:, k], "-", color=FILTERED_COLOUR, lw=1.4, label="filtered (Kalman)")
        ax.set_ylabel(AXIS_LABELS[k])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since start [s]")
    measured = int((m.status == 2).sum())
    fig.suptitle(
        f"{name} marker: raw vs filtered error  ({measured}/{len(t)} frames measured, "
        f"{len(coasting)} coasting spans)\n{data.title}"
    )
    handles, labels = axes[0].get_legend_handles_labels()
    _figure_legend(fig, handles, labels)
    path = out / f"errors_{name}.png"
    fig.savefig(path)
    return path


def _merged_figure(data: _RunData, out: Path) -> Path:
    est = data.estimates
    t = est.time_s - data.t0_s
    fig = _figure(11, 8.5)
    axes = fig.subplots(4, 1, sharex=True)
    colours = ["tab:green", "tab:orange", "tab:purple"]
    for k, ax in enumerate(axes):
        _shade(ax, _spans(est.stage == 0, t), LOST_COLOUR, "no valid track")
        for c, (name, m) in zip(colours, est.markers.items()):
            ax.plot(t, m.filtered[:, k], color=c, lw=0.9, alpha=0.6, label=f"{name} filtered")
        if est.has_truth:
            ax.plot(t, est.truth[:, k], color=TRUTH_COLOUR, lw=1.0, ls="--", label="truth")
        ax.plot(t, est.merged[:, k], color=FILTERED_COLOUR, lw=1.5, label="merged")
        ax.set_ylabel(AXIS_LABELS[k])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time since start [s]")
    title = "merged error"
    if est.has_truth:
        d = est.merged - est.truth
        d[:, 3] = (d[:, 3] + 180.0) % 360.0 - 180.0
        ok = np.isfinite(d).all(axis=1)
        if ok.any():
            rms = np.sqrt(np.mean(d[ok] ** 2, axis=0))
            title += (
                f"  (RMS vs truth: x {rms[0]:.2f} cm, y {rms[1]:.2f} cm, "
                f"z {rms[2]:.2f} cm, psi {rms[3]:.2f} deg)"
            )
    fig.suptitle(f"{title}\n{data.title}")
    handles, labels = axes[0].get_legend_handles_labels()
    _figure_legend(fig, handles, labels)
    path = out / "merged.png"
    fig.savefig(path)
    return path


def _stage_figure(data: _RunData, out: Path) -> Path:
    est = data.estimates
    t = est.time_s - data.t0_s
    fig = _figure(11, 6, left_in=1.3, bottom_in=0.6)
    ax_stage, ax_markers, ax_z = fig.subplots(
        3, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1.2, 2]}
    )
    ax_stage.step(t, est.stage, where="mid", color="tab:blue", lw=1.5)
    ax_stage.set_yticks(list(STAGE_NAMES), list(STAGE_NAMES.values()))
    ax_stage.set_ylim(-0.4, 3.4)
    ax_stage.set_ylabel("stage")
    ax_stage.grid(True, alpha=0.3)
    names = list(est.markers)
    status_colours = {2: "tab:green", 1: COASTING_COLOUR, 0: LOST_COLOUR, -1: LOST_COLOUR}
    for row, name in enumerate(names):
        status = est.markers[name].status
        for code, label in ((2, "measured"), (1, "coasting"), (0, "lost")):
            mask = status == code if code else (status <= 0)
            spans = _spans(mask, t)
            if spans:  # one collection per status, not one bar per span
                ax_markers.broken_barh(
                    [(a, b - a) for a, b in spans],
                    (row - 0.35, 0.7),
                    facecolors=status_colours[code],
                    label=label,
                )
    handles, labels = ax_markers.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    unique["no frame processed"] = Patch(facecolor="white", edgecolor="0.5")
    ax_markers.legend(unique.values(), unique.keys(), loc="upper left", ncol=4, fontsize=8)
    ax_markers.set_yticks(range(len(names)), names)
    ax_markers.set_ylim(-0.6, len(names) - 0.4 + 0.8)
    ax_markers.set_ylabel("track")
    if est.has_truth:
        ax_z.plot(t, est.truth[:, 2], color=TRUTH_COLOUR, ls="--", lw=1.0, label="truth")
    ax_z.plot(t, est.merged[:, 2], color=FILTERED_COLOUR, lw=1.4, label="merged estimate")
    ax_z.set_ylabel("target above gear\nz [cm]")
    ax_z.set_xlabel("time since start [s]")
    ax_z.grid(True, alpha=0.3)
    ax_z.legend(loc="upper right", fontsize=8)
    counts = {s: int((est.stage == s).sum()) for s in STAGE_NAMES}
    share = ", ".join(
        f"{STAGE_NAMES[s]} {100 * c / max(1, len(t)):.0f}%" for s, c in counts.items()
    )
    fig.suptitle(f"estimation stage over time ({share})\n{data.title}")
    path = out / "stage.png"
    fig.savefig(path)
    return path


def _gear_in_target(error: np.ndarray) -> np.ndarray:
    """(N, 3) gear position relative to the target centre in the target's axes x_T, y_T and
    height (z up, cm): from the error (target relative to gear, level frame) and its heading."""
    psi = np.radians(error[:, 3])
    c, s = np.cos(psi), np.sin(psi)
    ex, ey = error[:, 0], error[:, 1]
    # x_T is at heading psi in L; y_T = z_T x x_T with z_T down, i.e. psi - 90 deg.
    along_x = -(ex * c + ey * s)
    along_y = -(ex * s - ey * c)
    return np.column_stack([along_x, along_y, -error[:, 2]])


def _trajectory_figure(data: _RunData, out: Path) -> Path:
    est = data.estimates
    fig = _figure(13, 5.2, left_in=0.8, top_in=1.0, bottom_in=0.6, wspace=0.25)
    ax_top, ax_side_x, ax_side_y = fig.subplots(1, 3, gridspec_kw={"width_ratios": [1.2, 1, 1]})
    tracks = [("estimate (merged)", est.merged, FILTERED_COLOUR, "-")]
    if data.truth.error.size:
        tracks.append(("truth", data.truth.error, TRUTH_COLOUR, "--"))
    elif est.has_truth:
        tracks.append(("truth", est.truth, TRUTH_COLOUR, "--"))
    extent = 5.0
    for label, error, colour, style in tracks:
        ok = np.isfinite(error).all(axis=1)
        if not ok.any():
            continue
        p = _gear_in_target(error[ok])
        extent = max(extent, float(np.abs(p[:, :2]).max()) * 1.1)
        for ax, (i, j) in ((ax_top, (0, 1)), (ax_side_x, (0, 2)), (ax_side_y, (1, 2))):
            ax.plot(p[:, i], p[:, j], style, color=colour, lw=1.3, label=label)
            ax.plot(p[0, i], p[0, j], "o", color=colour, ms=6)
            ax.plot(p[-1, i], p[-1, j], "X", color=colour, ms=8)
    for size_cm, colour in ((15.0, "0.3"), (2.5, "tab:orange")):
        h = size_cm / 2
        ax_top.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], color=colour, lw=1.0)
        for ax in (ax_side_x, ax_side_y):
            ax.plot([-h, h], [0, 0], color=colour, lw=3 if size_cm < 10 else 1.5)
    ax_top.set_title("view from below (looking up at the target)")
    ax_top.set_xlabel("x_T [cm]")
    ax_top.set_ylabel("y_T [cm]")
    ax_top.set_xlim(-extent, extent)
    ax_top.set_ylim(-extent, extent)
    ax_top.set_aspect("equal")
    ax_side_x.set_title("side view along y_T")
    ax_side_x.set_xlabel("x_T [cm]")
    ax_side_x.set_ylabel("gear height relative to target [cm]")
    ax_side_y.set_title("side view along x_T")
    ax_side_y.set_xlabel("y_T [cm]")
    for ax in (ax_top, ax_side_x, ax_side_y):
        ax.grid(True, alpha=0.3)
        ax.axhline(0, color="0.6", lw=0.5) if ax is ax_top else None
        ax.axvline(0, color="0.6", lw=0.5)
    ax_top.legend(loc="upper right", fontsize=8, title="o start, X end", title_fontsize=8)
    fig.suptitle(
        f"gear trajectory relative to the target (target square 15 cm, 2.5 cm)\n{data.title}"
    )
    path = out / "trajectory.png"
    fig.savefig(path)
    return path


def _phase_spans(data: _RunData) -> list[tuple[str, float, float]]:
    spans: list[tuple[str, float, float]] = []
    for k, change in enumerate(data.phases):
        end = data.phases[k + 1].time_s if k + 1 < len(data.phases) else data.t_end_s
        spans.append((change.phase, change.time_s - data.t0_s, end - data.t0_s))
    return spans


def _phases_figure(data: _RunData, out: Path) -> Path:
    fig = _figure(11, 7, left_in=1.4, top_in=1.0, bottom_in=0.6)
    ax_gantt, ax_z, ax_err = fig.subplots(
        3, 1, sharex=True, gridspec_kw={"height_ratios": [2.2, 1.5, 1.5]}
    )
    spans = _phase_spans(data)
    names: list[str] = []
    for name, _, _ in spans:
        if name not in names:
            names.append(name)
    cmap = colormaps["tab10"]
    colour = {name: cmap(i % 10) for i, name in enumerate(names)}
    for name, a, b in spans:
        row = names.index(name)
        ax_gantt.barh(row, max(b - a, 1e-3), left=a, height=0.6, color=colour[name])
        for ax in (ax_z, ax_err):
            ax.axvspan(a, b, color=colour[name], alpha=0.12, lw=0)
    ax_gantt.set_yticks(range(len(names)), names)
    ax_gantt.invert_yaxis()
    ax_gantt.grid(True, axis="x", alpha=0.3)
    level_colour = {"warning": "tab:orange", "error": "tab:red"}
    for event in data.events:
        if event.level in level_colour:
            x = event.time_s - data.t0_s
            ax_gantt.axvline(x, color=level_colour[event.level], lw=1, ls=":")
            ax_gantt.annotate(
                event.text[:40],
                (x, 1.0),
                xycoords=("data", "axes fraction"),
                rotation=90,
                va="top",
                ha="right",
                fontsize=7,
                color=level_colour[event.level],
            )
    attempts = max((p.attempt for p in data.phases), default=0)
    ax_gantt.set_title(f"phase timeline ({len(spans)} phase changes, {attempts} attempt(s))")
    if len(data.states.time_s):
        ax_z.plot(
            data.states.time_s - data.t0_s,
            data.states.position_m[:, 2],
            color="tab:blue",
            lw=1.2,
            label="state estimate z",
        )
    if len(data.truth.time_s):
        ax_z.plot(
            data.truth.time_s - data.t0_s,
            data.truth.position_m[:, 2],
            color=TRUTH_COLOUR,
            ls="--",
            lw=1.0,
            label="truth z",
        )
    ax_z.set_ylabel("altitude [m]")
    ax_z.grid(True, alpha=0.3)
    if ax_z.lines:
        ax_z.legend(loc="upper left", fontsize=8)
    est = data.estimates
    if len(est):
        t = est.time_s - data.t0_s
        ax_err.plot(
            t,
            np.hypot(est.merged[:, 0], est.merged[:, 1]),
            color=FILTERED_COLOUR,
            lw=1.2,
            label="horizontal error, merged estimate",
        )
    if len(data.truth.time_s):
        ax_err.plot(
            data.truth.time_s - data.t0_s,
            np.hypot(data.truth.error[:, 0], data.truth.error[:, 1]),
            color=TRUTH_COLOUR,
            ls="--",
            lw=1.0,
            label="horizontal error, truth",
        )
    ax_err.set_ylabel("horizontal\nerror [cm]")
    ax_err.set_xlabel("time since start [s]")
    ax_err.grid(True, alpha=0.3)
    if ax_err.lines:
        ax_err.legend(loc="upper right", fontsize=8)
    fig.suptitle(data.title)
    path = out / "phases.png"
    fig.savefig(path)
    return path


def plot_run(run: RunLog, out_dir: Path) -> list[Path]:
    """Write every figure the run has data for; returns the files written, in FIGURES order.

    Per marker ``errors_<marker>.png``, then ``merged.png`` and ``stage.png`` (when there are
    estimates), ``trajectory.png`` (when there is a merged estimate or truth) and
    ``phases.png`` (always).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = _load(run)
    written = []
    if len(data.estimates):
        for name in data.estimates.markers:
            written.append(_marker_figure(data, name, out_dir))
        written.append(_merged_figure(data, out_dir))
        written.append(_stage_figure(data, out_dir))
    has_track = (
        np.isfinite(data.estimates.merged).all(axis=1).any() if len(data.estimates) else False
    )
    if has_track or data.truth.error.size:
        written.append(_trajectory_figure(data, out_dir))
    written.append(_phases_figure(data, out_dir))
    return written
