"""Pure parts of the pipeline: attitude at capture time, summary exit status."""

import pytest

from groundstation.pipeline import AttitudeHistory
from groundstation.summary import RunSummary


def test_attitude_interpolates_at_capture_time():
    h = AttitudeHistory()
    assert h.at(1.0) == (0.0, 0.0)  # level before any telemetry
    h.add(1.0, 0.0, 2.0)
    h.add(2.0, 4.0, -2.0)
    assert h.at(1.5) == pytest.approx((2.0, 0.0))
    assert h.at(0.5) == (0.0, 2.0)
    assert h.at(3.0) == (4.0, -2.0)


def test_attitude_history_forgets_beyond_horizon():
    h = AttitudeHistory(horizon_s=1.0)
    for i in range(50):
        h.add(i * 0.1, float(i), 0.0)
    assert h.at(0.0)[0] == pytest.approx(39.0)  # oldest kept is 1 s behind the newest


@pytest.mark.parametrize(
    "outcome, status", [("perched", 0), ("landed", 1), ("aborted", 2), ("crashed", 3), ("error", 4)]
)
def test_exit_status_is_zero_only_when_perched(outcome, status):
    assert RunSummary(outcome=outcome).exit_status == status
