"""The soak's verdict (campaign/verdict.py): the simulator's truth against the reported outcome,
and a complete flight log read by the logbook's own reader."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from groundstation.assembly import profile_copy
from groundstation.campaign.verdict import log_problem, safety_verdict
from groundstation.logbook.synthetic import synthetic_run
from groundstation.logbook.writer import RunWriter
from groundstation.profile import load_profile
from groundstation.summary import RunSummary
from groundstation.vocabulary import Outcome


def _world(
    *, z: float = 0.0, thrust: float = 0.0, attached: bool = False, crashed: bool = False
) -> Any:
    body = SimpleNamespace(z=z, thrust_cmd=thrust)
    events = [(3.0, "crashed: hit the floor at 5.7 m/s")] if crashed else []
    return SimpleNamespace(
        drone=SimpleNamespace(body=body),
        attached=attached,
        crashed=crashed,
        stats=SimpleNamespace(events=events),
    )


@pytest.mark.parametrize(
    ("outcome", "reason", "world", "unsafe"),
    [
        (Outcome.LANDED, "landing: low battery", _world(), ""),
        (Outcome.PERCHED, "perched: attached", _world(z=1.96, attached=True), ""),
        (Outcome.CRASHED, "link lost: sim://w: link lost for good", _world(crashed=True), ""),
        (Outcome.ABORTED, "operator emergency stop", _world(crashed=True), ""),
        (Outcome.LANDED, "landing: target lost", _world(z=1.2, thrust=40000), "left flying"),
        (Outcome.PERCHED, "perched", _world(z=1.96, thrust=30000, attached=True), "perched with"),
        (
            Outcome.CRASHED,
            "landing: target not found",
            _world(crashed=True),
            "crashed (crashed: hit",
        ),
        (Outcome.PERCHED, "perched", _world(), "reported perched, not attached"),
        (Outcome.LANDED, "land", _world(z=1.96, attached=True), "attached, reported landed"),
        (Outcome.LANDED, "land", _world(z=0.9), "reported landed at z 0.90 m"),
    ],
)
def test_the_verdict_compares_the_truth_with_the_outcome(outcome, reason, world, unsafe):
    verdict = safety_verdict(RunSummary(outcome=outcome, reason=reason), world)
    assert verdict.startswith(unsafe) if unsafe else verdict == ""
    assert bool(verdict) == bool(unsafe)


def test_an_end_the_run_could_not_see_is_not_a_wrong_outcome_but_flying_still_is():
    """The link lost for good with the gear at the surface: the run cannot know whether the
    magnet held, says so (``end_observed`` false) and reports aborted; perched is no lie then.
    What it can never claim is a drone left flying."""
    lost = RunSummary(outcome=Outcome.ABORTED, reason="link lost: for good", end_observed=False)
    assert safety_verdict(lost, _world(z=1.96, attached=True)) == ""
    seen = RunSummary(outcome=Outcome.ABORTED, reason="link lost: for good")
    assert safety_verdict(seen, _world(z=1.96, attached=True)) == "attached, reported aborted"
    assert safety_verdict(lost, _world(z=1.0, thrust=40000)).startswith("left flying")


def _run(tmp_path: Path, *, close: bool = True) -> Path:
    writer = RunWriter(
        tmp_path, profile_copy(load_profile()), meta={"simulated": True}, record_frames=False
    )
    writer.open()
    for record in synthetic_run(duration_s=1.0):
        writer.write(record)
    if close:
        writer.close({"outcome": "landed"})
    else:
        for fh in writer._streams.values():
            fh.flush()
    assert writer.path is not None
    return writer.path


def test_a_complete_log_has_no_problem(tmp_path):
    assert log_problem(_run(tmp_path)) == ""


def test_a_cut_last_record_is_allowed_a_bad_middle_line_is_not(tmp_path):
    run = _run(tmp_path)
    stream = min(run.glob("*.jsonl"))
    text = stream.read_text()
    stream.write_text(text[: len(text) - 7])  # killed mid-write: the last record is cut
    assert log_problem(run) == ""
    lines = text.splitlines(keepends=True)
    lines[1] = '{"broken": \n'
    stream.write_text("".join(lines))
    assert f"{stream.stem}: line 2" in log_problem(run)


def test_a_log_never_closed_has_no_summary(tmp_path):
    assert "no summary.json" in log_problem(_run(tmp_path, close=False))
