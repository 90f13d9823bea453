"""What the tutor needs from a parameter set, beyond what makes it a model.

Any valid parameter file builds a POMDP, but the tutor gives meaning to its labels: the actions
are its help activities (:class:`HelpAction`, in the file's order), the speed observations are
what its classifier reports (:class:`Speed`), and pretest levels 0..3 (the 8-question test's
levels) select a knowledge state. A file that differs (a 7th action, renamed actions that would
be mapped by position, two knowledge levels) is refused when it is read, before any solve.
"""

from __future__ import annotations

from atpomdp.domain import ATPOMDPParams, ParamsError
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.speed import Speed

#: The knowledge levels a pretest places a child on (``StudentRecord.pretest_level``).
PRETEST_LEVELS = 4


def check_tutor_params(params: ATPOMDPParams, origin: str) -> None:
    """Raise :class:`ParamsError` naming ``origin`` and the field the tutor cannot use."""
    wanted = {
        "actions": [action.label for action in HelpAction],
        "speed_obs": [speed.label for speed in Speed],
    }
    for field, labels in wanted.items():
        given = list(getattr(params, field))
        if given != labels:
            raise ParamsError(
                f"{origin}: field '{field}' must be {labels} (the tutor's own, in this order) "
                f"to be used by the tutor. Got {given} instead."
            )
    if len(params.knowledge_states) != PRETEST_LEVELS:
        raise ParamsError(
            f"{origin}: field 'knowledge_states' must have {PRETEST_LEVELS} levels to be used by "
            "the "
            f"tutor (pretest levels 0..{PRETEST_LEVELS - 1}). Got {len(params.knowledge_states)} "
            "instead."
        )
