"""Ctrl-C at a safe point: a SIGINT that arrives inside a critical section is acted on after it.

Python raises :class:`KeyboardInterrupt` at the next bytecode after SIGINT, wherever that is. Inside a plant
FMU built with pythonfmu the slave's Python code runs in this same interpreter, so the exception is raised in
the middle of ``fmi2DoStep``; pythonfmu turns it into ``fmi2Fatal`` and the instance is lost. Likewise, an
interrupt between two renames of one run's result files would leave a mix of old and new files.

:func:`deferred_interrupts` installs, for the duration of a ``with`` block (or of a call of a function it
decorates), a SIGINT handler that only records the signal. The block calls :func:`interrupt_point` at its
safe points (between two plant steps); that raises :class:`KeyboardInterrupt` there, and the end of the block
raises it if a signal arrived after the last safe point. The previous handler is restored on the way out.
Blocks nest (only the outermost one installs the handler), and nothing is installed outside the main thread
or when the program has its own SIGINT handler (or ignores SIGINT): then the block changes nothing. The handler
that a plant or controller FMU of this project installs over Python's default one (it defers a SIGINT that
arrives inside an FMI call, :class:`fmu_plant.fmi.guarded.SigintGuard`) counts as the default here.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from types import FrameType
from typing import Any

__all__ = ["Interrupts", "deferred_interrupts", "interrupt_point", "is_default_sigint_handler"]

#: the attribute that marks the FMUs' SIGINT guard (fmu_plant.fmi.guarded.SIGINT_GUARD_MARK; a plain name here,
#: so that this module does not import pythonfmu)
_FMU_GUARD_MARK = "waterflood_fmi_sigint_guard"


def is_default_sigint_handler(handler: Any) -> bool:
    """Whether ``handler`` behaves as Python's default SIGINT handler (it is, or it is the FMUs' guard over it).

    Parameters
    ----------
    handler : object
        A handler as :func:`signal.getsignal` returns it.
    """
    return handler is signal.default_int_handler or bool(getattr(handler, _FMU_GUARD_MARK, False))


class Interrupts:
    """The SIGINT recorder shared by every :func:`deferred_interrupts` block of this process."""

    def __init__(self) -> None:
        self.pending = False
        self._depth = 0
        #: the SIGINT handler replaced by the outermost block (a function, SIG_DFL/SIG_IGN or None)
        self._previous: Callable[[int, FrameType | None], Any] | int | None = None

    def _handler(self, _signum: int, _frame: FrameType | None) -> None:
        self.pending = True

    def check(self) -> None:
        """Raise :class:`KeyboardInterrupt` if a SIGINT arrived since the last check (a safe point)."""
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def _enter(self) -> None:
        if self._depth == 0:
            if threading.current_thread() is not threading.main_thread():
                return
            if not is_default_sigint_handler(signal.getsignal(signal.SIGINT)):
                return  # the program handles (or ignores) SIGINT itself: leave it alone
            self.pending = False
            self._previous = signal.signal(signal.SIGINT, self._handler)
        self._depth += 1

    def _exit(self) -> None:
        if self._depth == 0:
            return
        self._depth -= 1
        if self._depth == 0:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


_INTERRUPTS = Interrupts()


def interrupt_point() -> None:
    """A safe point: raise :class:`KeyboardInterrupt` if a SIGINT was recorded (no-op outside a block)."""
    _INTERRUPTS.check()


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[Interrupts]:
    """A block in which SIGINT is recorded instead of raised; see the module docstring.

    >>> with deferred_interrupts():            # doctest: +SKIP
    ...     for k in range(n):
    ...         interrupt_point()              # a Ctrl-C during the previous step is raised here
    ...         plant.do_step(t, h)
    """
    _INTERRUPTS._enter()
    ok = False
    try:
        yield _INTERRUPTS
        ok = True
    finally:
        _INTERRUPTS._exit()
    if ok and _INTERRUPTS._depth == 0:
        _INTERRUPTS.check()  # a signal after the last safe point, acted on now that the block is done
