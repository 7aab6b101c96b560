"""The three-stage merge and bumpless stage switching."""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.estimation.merge import StagedMerger, merge_pair
from groundstation.estimation.settings import MergeWeights
from groundstation.frames import PoseError, wrap_deg

W = MergeWeights()
LARGE = PoseError(10.0, -4.0, 30.0, 20.0)
SMALL = PoseError(12.0, -2.0, 28.0, 24.0)


def test_stage_1_large_only():
    assert merge_pair(LARGE, None, W) == (1, LARGE)


def test_stage_3_small_only():
    assert merge_pair(None, SMALL, W) == (3, SMALL)


def test_no_marker_no_stage():
    assert merge_pair(None, None, W) == (None, None)


def test_stage_2_applies_w_per_axis():
    w = MergeWeights(x=0.2, y=0.4, z=0.6, psi=0.8)
    stage, e = merge_pair(LARGE, SMALL, w)
    assert stage == 2
    assert e.x_cm == pytest.approx(0.2 * 10.0 + 0.8 * 12.0)
    assert e.y_cm == pytest.approx(0.4 * -4.0 + 0.6 * -2.0)
    assert e.z_cm == pytest.approx(0.6 * 30.0 + 0.4 * 28.0)
    assert e.psi_deg == pytest.approx(0.8 * 20.0 + 0.2 * 24.0)


def test_stage_2_blends_heading_on_the_circle():
    stage, e = merge_pair(
        PoseError(0, 0, 0, 178.0), PoseError(0, 0, 0, -178.0), MergeWeights(psi=0.5)
    )
    assert stage == 2
    assert abs(e.psi_deg) == pytest.approx(180.0)  # not 0, which is the opposite direction


def _track(t: np.ndarray, offset: float) -> list[PoseError]:
    return [
        PoseError(5 + 2 * x + offset, -3 + x, 40 - 5 * x + offset, wrap_deg(175 + 10 * x + offset))
        for x in t
    ]


def test_stream_through_all_three_stages_without_steps():
    """large only -> both -> small only -> both -> large only, tracks disagree by 2 units."""
    n = 40
    t = np.arange(5 * n) / 30.0
    large = _track(t, 0.0)
    small = _track(t, 2.0)
    present = (
        [(True, False)] * n
        + [(True, True)] * n
        + [(False, True)] * n
        + [(True, True)] * n
        + [(True, False)] * n
    )
    merger = StagedMerger(W, slew_frames=5)
    out = []
    stages = []
    for k in range(5 * n):
        a = large[k] if present[k][0] else None
        b = small[k] if present[k][1] else None
        stage, e = merger.update(a, b)
        stages.append(stage)
        out.append(e.as_array())
    assert (
        stages[0] == 1
        and stages[n + 10] == 2
        and stages[2 * n + 10] == 3
        and stages[4 * n + 10] == 1
    )
    out = np.array(out)
    d = np.diff(out, axis=0)
    d[:, 3] = [wrap_deg(v) for v in d[:, 3]]
    # Per-frame motion of the truth itself: 2/30 cm in x, 5/30 in z, 10/30 deg.
    motion = np.array([2, 1, 5, 10]) / 30.0
    disagreement = 2.0
    # With the fade, no step is bigger than motion + disagreement / slew_frames ...
    assert np.all(np.abs(d) <= motion + disagreement / 5 + 1e-9)
    # ... and long after each switch the output is exactly the paper's rule again.
    for k in (n - 1, 2 * n - 1, 3 * n - 1, 4 * n - 1, 5 * n - 1):
        a = large[k] if present[k][0] else None
        b = small[k] if present[k][1] else None
        _, rule = merge_pair(a, b, W)
        assert np.allclose(out[k], rule.as_array())


def test_hard_switch_step_is_bounded_by_disagreement():
    """Even with no fade the switch never jumps more than the tracks disagree."""
    merger = StagedMerger(W, slew_frames=0)
    _, before = merger.update(LARGE, SMALL)
    _, after = merger.update(LARGE, None)
    diff = np.abs(after.as_array() - before.as_array())
    disagreement = np.abs(LARGE.as_array() - SMALL.as_array())
    assert np.all(diff <= disagreement + 1e-9)
    assert np.any(diff > 0)  # and it does switch


def test_losing_all_tracks_resets_the_fade():
    merger = StagedMerger(W, slew_frames=5)
    merger.update(LARGE, SMALL)
    merger.update(LARGE, None)
    assert np.any(merger.offset != 0)
    assert merger.update(None, None) == (None, None)
    assert np.all(merger.offset == 0)
    stage, e = merger.update(None, SMALL)
    assert (stage, e) == (3, SMALL)
