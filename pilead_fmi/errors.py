"""The one exception type of ours: a message that names the thing and the fix.

The command line prints the message as one line and exits with the code; the
library raises it wherever a user's input or a plant stops the work.
"""

from __future__ import annotations

USAGE = 2
"""Exit code of a usage or input error: missing or broken file, unknown variable, bad setting."""
CANNOT_FINISH = 3
"""Exit code when the work could not finish: the procedure cannot conclude, the FMU failed."""
CRITERIA_FAILED = 1
"""Exit code of `batch` when a scenario's criteria failed."""


class PileadError(Exception):
    """An error the user can act on; ``exit_code`` is 2 (input) or 3 (could not finish)."""

    def __init__(self, message: str, exit_code: int = USAGE):
        super().__init__(message)
        self.exit_code = exit_code


class InputError(PileadError):
    """Bad input: a file, a variable name, a setting (exit code 2)."""

    def __init__(self, message: str):
        super().__init__(message, USAGE)


class CannotFinish(PileadError):
    """The work could not finish: the FMU failed, or the procedure cannot conclude (exit 3)."""

    def __init__(self, message: str):
        super().__init__(message, CANNOT_FINISH)


class PlantFailed(CannotFinish):
    """The plant itself failed (the FMU returned an error, crashed or hung), as opposed to a
    procedure that cannot conclude: nothing more can run on it (exit 3)."""
