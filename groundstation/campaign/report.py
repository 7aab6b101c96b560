"""The report a person reads: ``report.md`` and one picture, ``report.png``, from the table.

The picture: the success rate over the spec's two axes (each cell with perched / counted and
its 95 % Wilson interval), the median final error over the same axes, and the distributions of
final error and time to perch. The page: overall figures, a row per cell, the simulator's
health (runs flagged because physics fell behind, with the machine's load), and every run that
did not perch, with its seed and the exact command that replays it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from groundstation.campaign.plan import CampaignPlan
from groundstation.campaign.stats import CellFigures, by_axes, by_cell, figures
from groundstation.campaign.status import RunStatus
from groundstation.campaign.table import perched

PICTURE = "report.png"
PAGE = "report.md"


def _fmt(x: float | None, spec: str = ".2f", unit: str = "") -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:{spec}}{unit}"


def _rate(f: CellFigures) -> str:
    if not f.counted:
        return "-"
    lo, hi = f.interval
    return f"{100 * f.perched / f.counted:.0f} % ({100 * lo:.0f}-{100 * hi:.0f})"


def _value_text(v: Any) -> str:
    return (
        json.dumps(v)
        if isinstance(v, list | dict | str)
        else f"{v:g}"
        if isinstance(v, float)
        else str(v)
    )


def _axis_values(plan: CampaignPlan, key: str | None) -> list[Any]:
    if key is None:
        return [None]
    return list(plan.spec.grid[key])


def draw_picture(plan: CampaignPlan, rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    axes = plan.spec.axes
    x = axes[0] if axes else None
    y = axes[1] if len(axes) > 1 else None
    xs, ys = _axis_values(plan, x), _axis_values(plan, y)
    groups = by_axes(rows, x, y) if x else {(None, None): figures(rows)}
    rate = np.full((len(ys), len(xs)), np.nan)
    err = np.full((len(ys), len(xs)), np.nan)
    labels: dict[tuple[int, int], str] = {}
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            key = (_h(xv), _h(yv))
            f = groups.get(key)
            if f is None:
                labels[(j, i)] = "no runs"
                continue
            if f.counted:
                rate[j, i] = f.perched / f.counted
                lo, hi = f.interval
                labels[(j, i)] = f"{f.perched}/{f.counted}\n{100 * lo:.0f}-{100 * hi:.0f} %"
            else:
                labels[(j, i)] = "none\ncounted"
            if f.flagged:
                labels[(j, i)] += f"\n{f.flagged} flagged"
            med = f.error_pct(50)
            if med is not None:
                err[j, i] = med
    everything = figures(rows)
    fig, ax = plt.subplots(2, 2, figsize=(13, 10.5))
    title = f"{plan.spec.name}: {everything.perched}/{everything.counted} perched"
    lo, hi = everything.interval
    title += f" ({100 * lo:.0f}-{100 * hi:.0f} % at 95 %), {len(rows)} of {len(plan.runs)} runs"
    if everything.flagged:
        title += f", {everything.flagged} flagged (simulator behind)"
    loads = [r[k] for r in rows for k in ("load_start", "load_end") if r.get(k) is not None]
    if loads:
        title += (
            f"\nclock x{plan.spec.time_scale:g}, machine load {min(loads):.1f}-{max(loads):.1f}"
        )
    fig.suptitle(title)
    _heat(ax[0][0], rate, xs, ys, x, y, labels, "perch success rate", 0.0, 1.0, "RdYlGn")
    err_labels = {
        (j, i): _fmt(float(err[j, i]), ".2f") for j in range(len(ys)) for i in range(len(xs))
    }
    vmax = float(np.nanmax(err)) if np.isfinite(err).any() else 1.0
    _heat(ax[0][1], err, xs, ys, x, y, err_labels, "median final error (cm)", 0.0, vmax, "viridis")
    e = everything.errors_cm
    ax[1][0].hist(e, bins=min(30, max(5, len(e) // 3)) if e else 5, color="tab:blue")
    ax[1][0].set_xlabel("final horizontal error at attachment (cm, simulator truth)")
    ax[1][0].set_ylabel("perched runs")
    ax[1][0].set_title(
        f"final error: median {_fmt(everything.error_pct(50))}, p95 {_fmt(everything.error_pct(95))} cm"
    )
    t = everything.times_s
    ax[1][1].hist(t, bins=min(30, max(5, len(t) // 3)) if t else 5, color="tab:orange")
    ax[1][1].set_xlabel("time to perch (simulated s)")
    ax[1][1].set_ylabel("perched runs")
    ax[1][1].set_title(
        f"time to perch: median {_fmt(everything.time_pct(50), '.1f')}, "
        f"p95 {_fmt(everything.time_pct(95), '.1f')} s"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _h(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def _heat(
    ax: Any,
    data: Any,
    xs: list[Any],
    ys: list[Any],
    x: str | None,
    y: str | None,
    labels: dict[tuple[int, int], str],
    title: str,
    vmin: float,
    vmax: float,
    cmap: str,
) -> None:
    im = ax.imshow(data, origin="lower", cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
    ax.set_xticks(range(len(xs)), [_value_text(v) if v is not None else "" for v in xs])
    ax.set_yticks(range(len(ys)), [_value_text(v) if v is not None else "" for v in ys])
    ax.set_xlabel(x or "")
    ax.set_ylabel(y or "")
    ax.set_title(title)
    size = 8 if len(xs) * len(ys) <= 36 else 6
    for (j, i), text in labels.items():
        ax.text(i, j, text, ha="center", va="center", fontsize=size, color="black")
    ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.04)


def write_page(plan: CampaignPlan, rows: list[dict[str, Any]], path: Path, picture: str) -> None:
    spec = plan.spec
    every = figures(rows)
    lines = [
        f"# Campaign {spec.name}",
        "",
        f"Spec hash `{plan.spec_hash}`; profile `{spec.profile}`"
        + (f", sim profile `{spec.sim_profile}`" if spec.sim_profile else "")
        + f"; {len(plan.cells)} cells x {spec.runs_per_cell} seeded runs; clock x{spec.time_scale:g};"
        f" time limit {spec.time_limit_s:g} s per run.",
        "",
        f"![campaign report]({picture})",
        "",
        "## Overall",
        "",
        "| figure | value |",
        "|---|---|",
        f"| runs recorded | {len(rows)} of {len(plan.runs)} |",
        f"| counted (completed, simulator kept up) | {every.counted} |",
        f"| perched | {every.perched} ({_rate(every)} at 95 %) |",
        f"| outcomes (counted) | {', '.join(f'{k} {v}' for k, v in sorted(every.outcomes.items())) or '-'} |",
        f"| flagged: simulator fell behind (not counted) | {every.flagged} |",
        f"| timeouts / harness failures (not counted) | {every.timeouts} / {every.failed} |",
        (
            f"| final error median / p95 / max | {_fmt(every.error_pct(50))} / {_fmt(every.error_pct(95))} / "
            f"{_fmt(max(every.errors_cm) if every.errors_cm else None)} cm |"
        ),
        (
            f"| time to perch median / p95 / max | {_fmt(every.time_pct(50), '.1f')} / "
            f"{_fmt(every.time_pct(95), '.1f')} / {_fmt(max(every.times_s) if every.times_s else None, '.1f')} s |"
        ),
    ]
    loads = [r["load_start"] for r in rows if r.get("load_start") is not None]
    loads += [r["load_end"] for r in rows if r.get("load_end") is not None]
    if loads:
        lines.append(
            f"| machine load (1 min) during runs, min / max | {min(loads):.2f} / {max(loads):.2f} |"
        )
    lines += ["", "## Cells", ""]
    keys = list(spec.grid)
    head = [
        *keys,
        "runs",
        "counted",
        "perched (95 % CI)",
        "flagged",
        "timeouts",
        "failed",
        "error median cm",
        "time median s",
    ]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    cells = by_cell(rows)
    for c, values in enumerate(plan.cells):
        f = cells.get(c, CellFigures())
        cols = [_value_text(values[k]) for k in keys]
        cols += [
            str(f.runs),
            str(f.counted),
            _rate(f),
            str(f.flagged),
            str(f.timeouts),
            str(f.failed),
            _fmt(f.error_pct(50)),
            _fmt(f.time_pct(50), ".1f"),
        ]
        lines.append("| " + " | ".join(cols) + " |")
    not_perched = [r for r in rows if r.get("counted") and not perched(r)]
    lines += ["", f"## Runs that did not perch ({len(not_perched)})", ""]
    if not not_perched:
        lines.append("None.")
    for r in sorted(not_perched, key=lambda r: (r["cell"], r["seed"])):
        lines += _run_entry(plan, r)
    others = [r for r in rows if not r.get("counted")]
    lines += ["", f"## Runs not counted ({len(others)})", ""]
    lines.append(
        "Flagged runs: the simulator's physics fell behind its clock (`sim_lag_skips` > 0, "
        "usually a loaded machine), so the planner flew a world that jumped; timeouts and "
        "harness failures are not the planner's either. Each is listed to be re-run."
    )
    lines.append("")
    for r in sorted(others, key=lambda r: (r["cell"], r["seed"])):
        lines += _run_entry(plan, r)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _run_entry(plan: CampaignPlan, r: dict[str, Any]) -> list[str]:
    status = r.get("status")
    what = str(r.get("outcome") or status)
    if status == RunStatus.COMPLETED and not r.get("sim_ok"):
        what += f", flagged: {r.get('sim_lag_skips')} lag skips at load {r.get('load_start')}"
    elif status != RunStatus.COMPLETED:
        what = str(status)
    return [
        (
            f"- seed {r['seed']}, cell {r['cell']} ({plan.cell_label(int(r['cell']))}): "
            f"**{what}**: {r.get('reason') or r.get('error') or ''}"
        ),
        "",
        "  ```",
        f"  {r.get('replay')}",
        "  ```",
    ]


def write_report(plan: CampaignPlan, rows: list[dict[str, Any]], out: Path) -> Path:
    """Write ``report.md`` and ``report.png`` into ``out``; returns the page's path."""
    draw_picture(plan, rows, out / PICTURE)
    page = out / PAGE
    write_page(plan, rows, page, PICTURE)
    return page
