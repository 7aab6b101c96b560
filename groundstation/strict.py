"""Base class for every profile section: unknown keys are errors, assignments are validated.

``allow_inf_nan=False`` is the project's one finite-numbers rule: NaN and +/-inf are refused in
every float of every section (tuples and lists included), wherever a profile, a ``--set``
override or a sim profile comes from, so no comparison downstream can be passed by a NaN.
"""

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )
