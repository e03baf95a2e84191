"""Terminal helpers for long-running commands: a one-line live status, and Ctrl-C as a request to stop.

Both are plain objects made per run (no module state), cheap to import.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator


class StatusLine:
    """A status line rewritten in place on a terminal (nothing when stderr is not one), and notes above it.

    console: the rich stderr console notes are printed on (its ``is_terminal`` decides).
    """

    WIDTH = 110

    def __init__(self, console, stream=None):
        self.console = console
        self.stream = stream if stream is not None else sys.stderr
        self.tty = console.is_terminal

    def status(self, line: str) -> None:
        """Replace the status line (terminal only)."""
        if self.tty:
            self.stream.write("\r" + line[:self.WIDTH].ljust(self.WIDTH))
            self.stream.flush()

    def note(self, line: str) -> None:
        """A line that stays: the status line is wiped first."""
        if self.tty:
            self.stream.write("\r" + " " * self.WIDTH + "\r")
        self.console.print(line, markup=False)

    def clear(self) -> None:
        """Wipe the status line (terminal only)."""
        if self.tty:
            self.stream.write("\r" + " " * self.WIDTH + "\r")


class Interrupts:
    """What :func:`sigterm_as_ctrl_c` saw: :attr:`by` is 'SIGTERM' once SIGTERM came, else 'Ctrl-C'."""

    def __init__(self) -> None:
        self.by = "Ctrl-C"


@contextlib.contextmanager
def sigterm_as_ctrl_c() -> Iterator[Interrupts]:
    """Inside the block, SIGTERM (`kill`, `timeout`, docker stop, systemd) stops the command as Ctrl-C
    does (KeyboardInterrupt, as markercli.errors.Terminated: its line, its cleanup) instead of ending the
    process on the spot; the messages then say SIGTERM, not Ctrl-C (the yielded :class:`Interrupts`, or
    markercli.errors.stopped_by of the exception). Only in the main thread (signal handlers can be set
    there only); the previous handler comes back after."""
    from markercli.errors import Terminated

    seen = Interrupts()
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def _terminate(signum, _frame):
        seen.by = "SIGTERM"
        raise Terminated

    old = signal.signal(signal.SIGTERM, _terminate)
    try:
        yield seen
    finally:
        signal.signal(signal.SIGTERM, old)


class StopOnSignal:
    """SIGINT / SIGTERM: the first sets :attr:`stop` (a threading.Event) and calls `on_first`; the
    second sets :attr:`quit` and calls `on_second` (stop waiting for the vehicle, still write the
    summary); the third raises KeyboardInterrupt (quit at once). A context manager: the old handlers
    come back on exit. Outside the main thread (where Python cannot install handlers) it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_first: Callable[[], None], on_second: Callable[[], None] | None = None):
        self.stop = threading.Event()
        self.quit = threading.Event()
        self.on_first = on_first
        self.on_second = on_second or (lambda: None)
        self._old: dict = {}

    def _handle(self, signum, _frame) -> None:
        if self.quit.is_set():  # a third Ctrl-C: quit at once
            raise KeyboardInterrupt
        if self.stop.is_set():  # a second: stop waiting for the safe action
            self.quit.set()
            self.on_second()
            return
        self.stop.set()
        self.on_first()

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()
