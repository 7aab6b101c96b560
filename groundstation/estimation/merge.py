"""The paper's three-stage merge of the large and small marker errors.

Stage 1: only the large marker is valid -> its error. Stage 2: both -> W per axis (the weight is
the large marker's share; heading blended on the circle). Stage 3: only the small one -> its
error. ``merge_pair`` is the stateless rule (used by ``groundstation estimate`` on single images);
``StagedMerger`` adds bumpless switching for a stream, so that changing stage does not by itself
step the merged error (a step the planner would turn into a jerk).
"""

from __future__ import annotations

import numpy as np

from groundstation.estimation.settings import MergeWeights
from groundstation.frames import PoseError, blend_angles_deg, wrap_deg

__all__ = ["StagedMerger", "Variances", "large_weights", "merge_pair", "stage_of"]


def stage_of(large: PoseError | None, small: PoseError | None) -> int | None:
    """Stage from which markers are valid: 1 large only, 2 both, 3 small only, None neither."""
    if large is not None and small is not None:
        return 2
    if large is not None:
        return 1
    if small is not None:
        return 3
    return None


#: Per-axis variances (x, y, z cm^2, psi deg^2) of the two markers' errors, if known.
Variances = tuple[np.ndarray, np.ndarray] | None


def large_weights(weights: MergeWeights, variances: Variances = None) -> np.ndarray:
    """The large marker's share per axis (x, y, z, psi): the paper's fixed ``weights``, or
    with ``variances`` the inverse-variance weights (the minimum-variance blend of two
    independent estimates), so the marker that is doubtful on an axis counts less there."""
    if variances is not None:
        var_l, var_s = (np.asarray(v, float).reshape(4) for v in variances)
        total = var_l + var_s
        if np.all(np.isfinite(total)) and np.all(total > 0):
            share: np.ndarray = np.clip(var_s / total, 0.0, 1.0)
            return share
    return np.array([weights.x, weights.y, weights.z, weights.psi])


def _blend(large: PoseError, small: PoseError, w: np.ndarray) -> PoseError:
    return PoseError(
        w[0] * large.x_cm + (1.0 - w[0]) * small.x_cm,
        w[1] * large.y_cm + (1.0 - w[1]) * small.y_cm,
        w[2] * large.z_cm + (1.0 - w[2]) * small.z_cm,
        blend_angles_deg(large.psi_deg, small.psi_deg, float(w[3])),
    )


def merge_pair(
    large: PoseError | None,
    small: PoseError | None,
    weights: MergeWeights,
    variances: Variances = None,
) -> tuple[int | None, PoseError | None]:
    """``(stage, merged error)`` from the two markers' errors (either may be None).

    ``variances`` (large, small; per axis) switch stage 2 to inverse-variance weights.
    """
    stage = stage_of(large, small)
    if stage == 1:
        return 1, large
    if stage == 3:
        return 3, small
    if stage == 2:
        assert large is not None and small is not None
        return 2, _blend(large, small, large_weights(weights, variances))
    return None, None


def _as_stage(
    stage: int, large: PoseError | None, small: PoseError | None, weights: np.ndarray
) -> PoseError | None:
    """The merged error as ``stage`` would give it, or None if that stage's markers are absent."""
    if stage == 1:
        return large
    if stage == 3:
        return small
    if large is None or small is None:
        return None
    return _blend(large, small, weights)


def _difference(a: PoseError, b: PoseError) -> np.ndarray:
    d: np.ndarray = a.as_array() - b.as_array()
    d[3] = wrap_deg(float(d[3]))
    return d


def _add(e: PoseError, offset: np.ndarray) -> PoseError:
    v = e.as_array() + offset
    return PoseError.from_array(v)


class StagedMerger:
    """Staged merge for a stream of frames with bumpless stage switching.

    At a stage change the step that the switch alone would cause (old rule minus new rule,
    evaluated on the same per-marker values: this frame's where present, the previous frame's
    for a marker that just vanished) is added as an offset, which then fades out linearly over
    ``slew_frames`` frames. The step is a fraction of the two markers' disagreement (at most
    all of it), so the output never jumps by more than the tracks disagree, and after the fade
    the output is exactly the merge rule again.
    """

    def __init__(self, weights: MergeWeights, slew_frames: int = 5) -> None:
        self.weights = weights
        self.slew_frames = max(0, int(slew_frames))
        self.reset()

    def reset(self) -> None:
        self._stage: int | None = None
        self._prev_large: PoseError | None = None
        self._prev_small: PoseError | None = None
        self._offset0 = np.zeros(4)
        self._remaining = 0
        self._prev_variances: Variances = None

    @property
    def offset(self) -> np.ndarray:
        """The transition offset applied now (cm, cm, cm, deg)."""
        if self._remaining <= 0 or self.slew_frames == 0:
            return np.zeros(4)
        return self._offset0 * (self._remaining / self.slew_frames)

    @property
    def stage(self) -> int | None:
        return self._stage

    def update(
        self, large: PoseError | None, small: PoseError | None, variances: Variances = None
    ) -> tuple[int | None, PoseError | None]:
        """Merge one frame's (filtered) per-marker errors; advances the fade by one frame.

        ``variances`` (large, small; per axis) give stage 2 inverse-variance weights.
        """
        # Fade the previous transition by one frame before possibly starting a new one.
        current = self.offset
        if self._remaining > 0:
            self._remaining -= 1
            current = self.offset
        stage, merged = merge_pair(large, small, self.weights, variances)
        if stage is None:
            self.reset()
            return None, None
        if variances is not None:
            self._prev_variances = variances
        w = large_weights(
            self.weights, variances if variances is not None else self._prev_variances
        )
        if self._stage is not None and stage != self._stage and self.slew_frames > 0:
            ref_large = large if large is not None else self._prev_large
            ref_small = small if small is not None else self._prev_small
            old = _as_stage(self._stage, ref_large, ref_small, w)
            new = _as_stage(stage, ref_large, ref_small, w)
            if old is not None and new is not None:
                self._offset0 = current + _difference(old, new)
                self._remaining = self.slew_frames
                current = self._offset0
        self._stage = stage
        self._prev_large, self._prev_small = large, small
        assert merged is not None
        return stage, _add(merged, current) if np.any(current) else merged

    def apply(
        self, large: PoseError | None, small: PoseError | None, variances: Variances = None
    ) -> PoseError | None:
        """Merge values (e.g. predicted to "now") with the current offset, without advancing."""
        stage, merged = merge_pair(large, small, self.weights, variances)
        if merged is None:
            return None
        current = self.offset
        if stage != self._stage:
            return merged
        return _add(merged, current) if np.any(current) else merged
