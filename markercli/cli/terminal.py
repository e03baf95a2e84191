"""Terminal helpers for long-running commands: a one-line live status, and Ctrl-C as a request to stop.

Both are plain objects made per run (no module state), cheap to import.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable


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


class StopOnSignal:
    """SIGINT / SIGTERM set :attr:`stop` (a threading.Event) and call `on_first` once; a second signal
    raises KeyboardInterrupt (quit at once). A context manager: the old handlers come back on exit.
    Outside the main thread (where Python cannot install handlers) it does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, on_first: Callable[[], None]):
        self.stop = threading.Event()
        self.on_first = on_first
        self._old: dict = {}

    def _handle(self, signum, _frame) -> None:
        if self.stop.is_set():  # a second Ctrl-C: stop waiting for the safe action
            raise KeyboardInterrupt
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
