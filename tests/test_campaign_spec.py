"""Campaign specs, plans, the table and the report: everything but flying (fast)."""

import csv
import io
import math
import shlex
from pathlib import Path

import pytest

from groundstation.campaign.plan import build_run_profile, plan_campaign, toml_value
from groundstation.campaign.progress import Progress
from groundstation.campaign.report import write_report
from groundstation.campaign.spec import CampaignSpecError, load_spec
from groundstation.campaign.stats import by_cell, wilson_interval
from groundstation.campaign.status import RunStatus
from groundstation.campaign.table import ResultsTable, finish_row
from groundstation.cli import build_parser
from groundstation.commands.fly import profile_options
from groundstation.profile import load_with_overrides

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _spec(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def _problems(tmp_path: Path, text: str) -> str:
    with pytest.raises(CampaignSpecError) as info:
        spec = load_spec(_spec(tmp_path, text))
        plan_campaign(spec, tmp_path / "spec.toml")
    message = str(info.value)
    assert "spec.toml" in message
    return message


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_example_specs_plan(path):
    spec = load_spec(path)
    plan = plan_campaign(spec, path)
    assert len(plan.runs) == len(plan.cells) * spec.runs_per_cell


def test_unknown_top_level_key_is_refused_with_a_suggestion(tmp_path):
    message = _problems(tmp_path, "runs_per_cel = 3\n")
    assert "runs_per_cel: unknown key" in message and "runs_per_cell" in message


def test_unknown_grid_key_is_refused_with_a_suggestion(tmp_path):
    message = _problems(tmp_path, '[grid]\n"sim.radio_latenzy_ms" = [0, 10]\n')
    assert "grid.'sim.radio_latenzy_ms'" in message
    assert "did you mean 'sim.radio_latency_ms'" in message


def test_nested_tables_are_dotted_keys(tmp_path):
    spec = load_spec(_spec(tmp_path, "[grid.sim]\nradio_latency_ms = [0, 10]\n"))
    assert list(spec.grid) == ["sim.radio_latency_ms"]


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("[grid]\nwind_speed_mps = [0.0, nan]\n", "grid.wind_speed_mps[1] = nan"),
        ('[fixed]\n"sim.radio_latency_ms" = inf\n', "fixed.sim.radio_latency_ms = inf"),
        ("[random]\nwind_speed_mps = [0.0, inf]\n", "wind_speed_mps[1] = inf"),
        ("time_scale = nan\n", "time_scale = nan"),
    ],
)
def test_nan_and_inf_are_refused_everywhere(tmp_path, text, where):
    message = _problems(tmp_path, text)
    assert where in message and "finite" in message


def test_a_grid_value_the_profile_refuses_stops_the_campaign_before_any_run(tmp_path):
    message = _problems(tmp_path, '[grid]\n"sim.radio_loss_rate" = [0.0, 1.5]\n')
    assert "cell 1 (sim.radio_loss_rate=1.5)" in message
    assert "sim.radio_loss_rate" in message
    assert "cell 0" not in message  # the good cell is fine


def test_seed_and_clock_are_the_campaigns_own(tmp_path):
    message = _problems(tmp_path, '[grid]\n"sim.seed" = [1, 2]\n')
    assert "first_seed" in message


def test_a_condition_and_the_key_it_sets_cannot_both_be_given(tmp_path):
    message = _problems(
        tmp_path, '[fixed]\n"sim.wind_mean_mps" = [0.1, 0, 0]\n[grid]\nwind_speed_mps = [0.1]\n'
    )
    assert "wind_speed_mps and 'sim.wind_mean_mps' both set" in message


def test_report_axes_must_be_grid_keys(tmp_path):
    message = _problems(tmp_path, '[grid]\nwind_speed_mps = [0.1]\n[report]\naxes = ["a", "b"]\n')
    assert "report.axes: 'a' is not a grid key" in message


def test_unknown_profile_is_named(tmp_path):
    message = _problems(tmp_path, 'profile = "no_such_profile"\n')
    assert "no_such_profile" in message


SWEEP = """
name = "t"
runs_per_cell = 3
first_seed = 10
[fixed]
"sim.camera_drop_rate" = 0.1
[grid]
wind_speed_mps = [0.0, 0.2]
"sim.radio_latency_ms" = [0, 100, 200]
[random]
start_offset_m = [0.0, 0.3]
"sim.camera_drop_burst_frames" = [2, 6]
"""


def test_every_run_has_its_own_seed_interleaved_over_the_cells(tmp_path):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    seeds = [r.seed for r in plan.runs]
    assert sorted(seeds) == list(range(10, 10 + 18))
    assert [r.cell for r in plan.runs[:6]] == [0, 1, 2, 3, 4, 5]  # every cell early on
    assert len({r.key for r in plan.runs}) == 18
    assert all(isinstance(r.conditions["sim.camera_drop_burst_frames"], int) for r in plan.runs)


def test_more_runs_per_cell_keep_the_runs_already_planned(tmp_path):
    few = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    more = plan_campaign(load_spec(_spec(tmp_path, SWEEP.replace("= 3", "= 5", 1))))
    assert {r.key for r in few.runs} < {r.key for r in more.runs}
    changed = plan_campaign(load_spec(_spec(tmp_path, SWEEP.replace("0.1\n", "0.2\n", 1))))
    assert changed.spec_hash != few.spec_hash


def test_the_replay_command_flies_exactly_the_runs_profile(tmp_path):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    parser = build_parser()
    for run in plan.runs[:7]:
        argv = shlex.split(run.replay)
        assert argv[:3] == ["groundstation", "fly", "--sim"]
        assert f"--seed {run.seed}" in run.replay
        profile = load_with_overrides(**profile_options(parser.parse_args(argv[1:])))
        assert profile.model_dump(mode="json") == run.profile
        assert profile.sim.seed == run.seed and profile.sim.time_scale == plan.spec.time_scale
    # The condition reached the simulator: |wind| is the cell's speed.
    run = next(r for r in plan.runs if r.conditions["wind_speed_mps"] == 0.2)
    vx, vy, vz = build_run_profile(run.argv).sim.wind_mean_mps
    assert math.hypot(vx, vy) == pytest.approx(0.2, abs=2e-6) and vz == 0.0


@pytest.mark.parametrize("value", [0.1, 1 / 3, -0.0, 5, True, "retry", [0.1, 2, -3.5e-7]])
def test_toml_values_round_trip_exactly(value):
    import tomllib

    assert tomllib.loads(f"v = {toml_value(value)}")["v"] == value


def test_wilson_interval():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    lo, hi = wilson_interval(50, 100)
    assert (lo, hi) == (pytest.approx(0.4038, abs=1e-4), pytest.approx(0.5962, abs=1e-4))


def _row(plan, run, status=RunStatus.COMPLETED, outcome="perched", skips=0, err=0.2):
    raw = {
        "key": run.key,
        "seed": run.seed,
        "status": status,
        "outcome": outcome if status == RunStatus.COMPLETED else None,
        "sim_lag_skips": skips,
        "final_error_cm": err if outcome == "perched" else None,
        "time_to_perch_s": 14.5 if outcome == "perched" else None,
        "duration_s": 20.0,
        "wall_s": 7.0,
        "reason": f"reason {run.seed}",
        "state_after": {"sim_worlds": ["sim://world1"]},
        "output_tail": "log",
    }
    return finish_row(
        raw,
        cell=run.cell,
        conditions=run.conditions,
        replay=run.replay,
        time_scale=plan.spec.time_scale,
    )


def test_table_round_trips_and_survives_a_row_cut_by_a_kill(tmp_path):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    table = ResultsTable(tmp_path / "results.csv", plan.spec.varied_keys)
    rows = [_row(plan, r) for r in plan.runs[:3]]
    for row in rows:
        table.append(row)
    back = table.read()
    assert [r["key"] for r in back] == [r["key"] for r in rows]
    assert back[0]["wind_speed_mps"] == rows[0]["wind_speed_mps"]
    assert back[1]["final_error_cm"] == 0.2 and back[1]["counted"] is True
    assert back[2]["real_time_factor"] == pytest.approx(20.0 / (7.0 * 3.0), abs=1e-3)
    assert "state_after" not in back[0] and "output_tail" not in back[0]
    with (tmp_path / "results.csv").open("a") as fh:
        fh.write(rows[0]["key"] + ",0,0.0")  # a kill in the middle of a write
    assert len(table.read()) == 3
    table.append(_row(plan, plan.runs[3]))
    assert [r["seed"] for r in table.read()] == [r.seed for r in plan.runs[:4]]
    with (tmp_path / "results.csv").open(newline="") as fh:
        assert all(len(line) == len(table.columns) for line in csv.reader(fh))


def test_a_table_of_another_spec_is_refused(tmp_path):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    ResultsTable(tmp_path / "results.csv", ["other"]).append({"key": "x"})
    with pytest.raises(CampaignSpecError, match="another spec"):
        ResultsTable(tmp_path / "results.csv", plan.spec.varied_keys).read()


def test_flagged_runs_are_not_counted_as_failures_and_failures_come_with_replays(tmp_path):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    runs = [r for r in plan.runs if r.cell == 0]
    rows = [
        _row(plan, runs[0]),
        _row(plan, runs[1], outcome="landed", skips=12),  # simulator behind: flagged
        _row(plan, runs[2], outcome="crashed"),  # a real failure
    ]
    cell = by_cell(rows)[0]
    assert (cell.runs, cell.counted, cell.perched, cell.flagged) == (3, 2, 1, 1)
    page = write_report(plan, rows, tmp_path)
    text = page.read_text()
    assert (tmp_path / "report.png").stat().st_size > 10_000
    failures = text.split("## Runs that did not perch (1)")[1].split("## Runs not counted")[0]
    assert f"seed {runs[2].seed}" in failures and runs[2].replay in failures
    assert f"seed {runs[1].seed}" not in failures
    flagged = text.split("## Runs not counted (1)")[1]
    assert f"seed {runs[1].seed}" in flagged and "12 lag skips" in flagged


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("tty", [True, False])
def test_progress_shows_runs_done_success_so_far_and_time_left(tmp_path, tty):
    plan = plan_campaign(load_spec(_spec(tmp_path, SWEEP)))
    stream = _Terminal() if tty else io.StringIO()
    rows = [_row(plan, plan.runs[0]), _row(plan, plan.runs[1], outcome="landed")]
    with Progress(len(plan.runs), already=2, stream=stream) as progress:
        for row in rows:
            progress.update(row, plan.cell_label(row["cell"]))
    text = stream.getvalue()
    assert "4/18" in text and "success 1/2 (50 %)" in text and "left ~" in text
    if tty:
        assert text.count("\r") == 3 and "[#" in text  # redrawn in place
    else:
        assert "\r" not in text and len(text.splitlines()) == 2  # a plain line per run
