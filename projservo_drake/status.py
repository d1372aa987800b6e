"""Status codes shared by controller blocks, the monitor and the metrics.

Controller blocks publish a numeric code on their ``status`` port (vector
ports carry floats); :data:`CONTROLLER_STATUS_NAMES` maps it to text.
"""

import enum


class ControllerStatus(enum.IntEnum):
    """Why a controller block is (not) commanding motion.

    Any code other than OK latches: the block commands zero velocity from then
    on and the run ends as ``stopped_unsafe``.
    """

    OK = 0
    MARKERS_MISSING = 1
    SINGULAR = 2
    NOT_REACHABLE = 3
    NAN_INPUT = 4
    INTERNAL_ERROR = 5
    NO_OBSERVATION = 6  # nothing captured yet: wait, not a fault


CONTROLLER_STATUS_NAMES = {s.value: s.name.lower() for s in ControllerStatus}

# Outcomes of a run, as written to metrics.json["status"].
RUN_STATUSES = (
    "converged",
    "not_converged",
    "diverged",
    "stopped_unsafe",
    "error",
    # The user stopped the run (Ctrl-C, SIGTERM); the log up to then is kept.
    "interrupted",
)


class ControlFault(Exception):
    """Raised by a control law when it must not command motion.

    ``status`` is the :class:`ControllerStatus` the block latches (a member or its integer
    code; ``OK`` is not a fault: ValueError, as for an unknown code).
    """

    def __init__(self, status: ControllerStatus, message: str = ""):
        try:
            status = ControllerStatus(status)
        except ValueError:
            raise ValueError(
                f"ControlFault: unknown status {status!r} (expected a ControllerStatus)"
            ) from None
        if status == ControllerStatus.OK:
            raise ValueError("ControlFault: OK is not a fault (return the command instead)")
        super().__init__(message or status.name.lower())
        self.status = status
