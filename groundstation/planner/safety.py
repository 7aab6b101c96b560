"""The safety rules and operator requests, as one pure function of this tick's facts.

``judge`` is checked on every tick before the phase's own step, in this order: crash or tumble,
(landing: requests are ignored), lost link, stale or missing state, setpoints held for bad
values, a land request or low battery (deferred during the push), a hold request (deferred
during the push), a resume, the perch time limit. It returns the transition to make (or None),
the request latches after this tick and the events to log; it changes nothing itself, so each
rule is tested by calling it, and ``docs/planner.md`` lists the same table.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from groundstation import records
from groundstation.planner.phases.sets import PUSH_PHASES, TIMED_PHASES
from groundstation.planner.requests import Requests
from groundstation.planner.settings import PlannerSettings
from groundstation.planner.transition import Cause, Note, Transition
from groundstation.vocabulary import EventLevel, Phase


@dataclass(frozen=True, slots=True)
class Facts:
    """What the rules look at on this tick (all computed before, nothing fetched)."""

    now_s: float
    supervisor: records.SupervisorState | None
    link_ok: bool
    state_age_s: float  # math.inf without a state estimate
    state_missing: bool  # no state estimate at all this tick
    battery_low: str | None  # the reason, once the low-battery rule holds
    bad_setpoint: tuple[str, float] | None  # what is wrong and for how long (guard.py)
    perch_clock_s: float | None  # first entry into pose estimation
    held_from: Phase | None  # the phase a hold interrupted


@dataclass(frozen=True, slots=True)
class Verdict:
    transition: Transition | None
    requests: Requests
    notes: tuple[Note, ...] = ()


def resume_transition(held_from: Phase | None) -> Transition:
    """Back to approach or search if held there, else re-estimate before moving."""
    if held_from is Phase.APPROACH:
        return Transition(Phase.APPROACH, "resume: approach")
    if held_from is Phase.SEARCH or held_from is None:
        return Transition(Phase.SEARCH, "resume: search")
    return Transition(Phase.POSE_ESTIMATION, f"resume after hold in {held_from}: re-estimate")


def judge(phase: Phase, facts: Facts, requests: Requests, s: PlannerSettings) -> Verdict:
    """The safety rules for a non-terminal ``phase``; see the module docstring for the order."""
    r = requests
    notes: list[Note] = []

    def verdict(t: Transition | None) -> Verdict:
        return Verdict(t, r, tuple(notes))

    sup = facts.supervisor
    if sup is not None and (sup.crashed or sup.tumbled):
        what = "crash" if sup.crashed else "tumble"
        return verdict(Transition(Phase.CRASHED, f"supervisor reports {what}"))
    if not facts.link_ok and r.link_lost is None:
        r = dataclasses.replace(r, link_lost="link lost")
    if phase is Phase.LANDING:
        # Already doing the safe thing; only a crash or an emergency stop overrides it.
        for request in (r.hold, r.land):
            if request is not None:
                notes.append(Note(EventLevel.INFO, f"{request}: ignored while landing"))
        if r.resume:
            notes.append(Note(EventLevel.WARNING, "resume ignored: landing"))
        r = dataclasses.replace(r, hold=None, land=None, resume=False)
        return verdict(None)
    if r.link_lost is not None:
        return verdict(Transition(Phase.LANDING, f"{r.link_lost}: land", cause=Cause.LINK_LOST))
    if facts.state_age_s > s.max_state_age_s:
        shown = "none" if facts.state_missing else f"{facts.state_age_s:.2f} s old"
        return verdict(
            Transition(Phase.LANDING, f"state estimate {shown} (> {s.max_state_age_s} s): land")
        )
    if facts.bad_setpoint is not None and facts.bad_setpoint[1] >= s.max_state_age_s:
        what, for_s = facts.bad_setpoint
        return verdict(Transition(Phase.LANDING, f"{what} for {for_s:.1f} s: land"))
    land_reason = r.land or facts.battery_low
    if land_reason is not None:
        if phase in PUSH_PHASES and s.defer_land_during_perch:
            if r.deferred_land is None:
                r = dataclasses.replace(r, deferred_land=land_reason)
                notes.append(
                    Note(EventLevel.WARNING, f"{land_reason}: land after this perch attempt ends")
                )
            r = dataclasses.replace(r, land=None)
        else:
            return verdict(Transition(Phase.LANDING, land_reason))
    if r.hold is not None:
        reason = r.hold
        r = dataclasses.replace(r, hold=None)
        if phase in PUSH_PHASES:
            r = dataclasses.replace(r, deferred_hold=reason)
            notes.append(Note(EventLevel.INFO, f"{reason}: hold after this perch attempt ends"))
        elif phase is Phase.HOLD:
            notes.append(Note(EventLevel.INFO, f"{reason}: already holding"))
        else:
            return verdict(Transition(Phase.HOLD, reason, held_from=phase))
    if r.resume:
        r = dataclasses.replace(r, resume=False)
        if phase is Phase.HOLD:
            return verdict(resume_transition(facts.held_from))
        if r.deferred_hold is not None:
            r = dataclasses.replace(r, deferred_hold=None)
            notes.append(Note(EventLevel.INFO, "resume: deferred hold cancelled"))
        else:
            notes.append(Note(EventLevel.WARNING, f"resume ignored: not holding (phase {phase})"))
    if (
        phase in TIMED_PHASES
        and facts.perch_clock_s is not None
        and facts.now_s - facts.perch_clock_s >= s.perch_time_limit_s
    ):
        return verdict(
            Transition(Phase.LANDING, f"perch time limit {s.perch_time_limit_s:.0f} s passed: land")
        )
    return verdict(None)
