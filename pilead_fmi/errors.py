"""The one exception type of ours: a message that names the thing and the fix.

The command line prints the message as one line and exits with the code; the
library raises it wherever a user's input or a plant stops the work.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

from .text import printable  # re-exported: the one escape of what an FMU says

__all__ = ["CANNOT_FINISH", "CRITERIA_FAILED", "INTERRUPTED", "NOT_OK", "OUTPUT_CLOSED",
           "TERMINATED", "USAGE", "CannotFinish", "InputError", "InterruptShield",
           "PileadError", "PlantFailed", "Terminated", "printable", "terminate_raises",
           "uninterrupted"]

USAGE = 2
"""Exit code of a usage or input error: missing or broken file, unknown variable, bad setting."""
CANNOT_FINISH = 3
"""Exit code when the work could not finish: the procedure cannot conclude, the FMU failed."""
CRITERIA_FAILED = 1
"""Exit code of `batch` when a scenario's criteria failed."""
NOT_OK = 4
"""Exit code of `tune` when it finished but recommends no controller whose verdict is ok
(docs/verdicts.md): every controller it built is unstable, unsettled, fragile or not
measured on this plant."""
INTERRUPTED = 130
"""Exit code after Ctrl-C (128 + SIGINT), what finished kept."""
TERMINATED = 143
"""Exit code after SIGTERM (128 + SIGTERM: what CI sends on cancel), what finished kept."""
OUTPUT_CLOSED = 141
"""Exit code when the reader of stdout left before the output ended (128 + SIGPIPE, what a
shell tool gives under ``| head``), what finished kept."""


class Terminated(BaseException):
    """SIGTERM arrived (raised by :func:`terminate_raises`'s handler): unwinds like Ctrl-C."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated()


def terminate_raises() -> Any:
    """From now on SIGTERM (what CI sends on cancel) unwinds like Ctrl-C, so that what ran
    is kept; returns the handler it replaced (None off the main thread, where it does
    nothing)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _raise_terminated)


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Ctrl-C and SIGTERM are ignored inside: what finishes the files of an interrupted
    session (the log's footer, the result, a batch's reports) must not be cut by a second
    one. Off the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN), signal.signal(signal.SIGTERM,
                                                                       signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old[0])
        signal.signal(signal.SIGTERM, old[1])


class InterruptShield:
    """Ctrl-C and SIGTERM around work whose files must be finished (a session, a batch):
    the first one unwinds it (KeyboardInterrupt, or Terminated where :func:`terminate_raises`
    is in force); every later one, however soon (a double Ctrl-C 1 ms apart), and any that
    arrives once :meth:`closing` is called, is held instead, so that nothing can cut the
    result while it is written. A signal held while the work finished normally is raised
    when the block ends, after the files. Off the main thread, or where another handler is
    installed, it leaves the signals alone.
    """

    def __init__(self) -> None:
        self.held: type[BaseException] | None = None
        self._raised = False
        self._closing = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> InterruptShield:
        if threading.current_thread() is not threading.main_thread():
            return self
        ours = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: _raise_terminated}
        for signum, expected in ours.items():
            if signal.getsignal(signum) is expected:
                self._old[signum] = signal.signal(signum, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        exc = KeyboardInterrupt if signum == signal.SIGINT else Terminated
        if self._raised or self._closing:
            self.held = self.held or exc
            return
        self._raised = True
        raise exc()

    def closing(self) -> None:
        """From here on every signal is held: the files are being finished."""
        self._closing = True

    def __exit__(self, exc_type: Any, *rest: Any) -> None:
        for signum, old in self._old.items():
            signal.signal(signum, old)
        self._old = {}
        if exc_type is None and self.held is not None and not self._raised:
            raise self.held()


class PileadError(Exception):
    """An error the user can act on; ``exit_code`` is 2 (input) or 3 (could not finish)."""

    def __init__(self, message: str, exit_code: int = USAGE):
        super().__init__(message)
        self.exit_code = exit_code


class InputError(PileadError, ValueError):
    """Bad input: a file, a variable name, a setting (exit code 2).

    A ValueError too, so that a library caller's ``except ValueError`` holds.

    Parameters
    ----------
    message : str
        What is wrong and the fix, without naming the input at fault where ``field`` does.
    field : str, optional
        The input at fault by its Python name: a field of
        :class:`~pilead_fmi.wiring.PlantSpec` or :class:`~pilead_fmi.tuning.TuningSettings`,
        ``analysis.NAME`` for an analysis setting, ``params.NAME`` for a start value. Each
        front end spells it its own way (:meth:`spelled`): the command line ``--kp-range``,
        a matrix file ``settings.kp_range``.

    Examples
    --------
    >>> err = InputError("must contain 1, e.g. (0.1, 10)", field="kp_range")
    >>> str(err)
    'kp_range: must contain 1, e.g. (0.1, 10)'
    >>> err.spelled(lambda f: "--" + f.replace("_", "-"))
    '--kp-range: must contain 1, e.g. (0.1, 10)'
    """

    def __init__(self, message: str, field: str | None = None):
        self.message = message
        self.field = field
        super().__init__(self.spelled(), USAGE)

    def spelled(self, spell: Callable[[str], str] = str) -> str:
        """The one-line message with the field named by ``spell``."""
        return f"{spell(self.field)}: {self.message}" if self.field else self.message

    def within(self, prefix: str) -> InputError:
        """The same error about a field of the part called ``prefix`` (``analysis``)."""
        return InputError(self.message, f"{prefix}.{self.field}" if self.field else prefix)

    def __reduce__(self) -> tuple:  # the field survives a trip to a child process
        return InputError, (self.message, self.field)


class CannotFinish(PileadError):
    """The work could not finish: the FMU failed, or the procedure cannot conclude (exit 3)."""

    def __init__(self, message: str):
        super().__init__(message, CANNOT_FINISH)


class PlantFailed(CannotFinish):
    """The plant itself failed (the FMU returned an error, crashed or hung), as opposed to a
    procedure that cannot conclude: nothing more can run on it (exit 3)."""
