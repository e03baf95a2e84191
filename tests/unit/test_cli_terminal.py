"""The fly command's terminal helpers: the live status line and Ctrl-C as a request to stop."""

from __future__ import annotations

import io
import os
import signal
import threading

import pytest

from markercli.cli.terminal import StatusLine, StopOnSignal


class _Console:
    def __init__(self, tty: bool):
        self.is_terminal = tty
        self.printed: list[str] = []

    def print(self, line, markup=True):
        self.printed.append(line)


def test_status_line_is_rewritten_in_place_on_a_terminal_and_wiped_before_a_note():
    con, stream = _Console(True), io.StringIO()
    term = StatusLine(con, stream)
    term.status("x" * 200)
    assert stream.getvalue() == "\r" + "x" * StatusLine.WIDTH
    term.note("camera: the simulator's camera model")
    assert stream.getvalue().endswith("\r" + " " * StatusLine.WIDTH + "\r")
    assert con.printed == ["camera: the simulator's camera model"]
    term.clear()
    assert stream.getvalue().endswith("\r\r" + " " * StatusLine.WIDTH + "\r")


def test_no_status_line_when_stderr_is_not_a_terminal_but_notes_still_print():
    con, stream = _Console(False), io.StringIO()
    term = StatusLine(con, stream)
    term.status("SEARCH 3/5")
    term.note("stopping")
    term.clear()
    assert stream.getvalue() == ""
    assert con.printed == ["stopping"]


def test_first_signal_stops_second_quits_waiting_third_raises_and_the_old_handler_comes_back():
    """Issue 26.6: the second Ctrl-C no longer raises (fly still writes its summary and says where the
    vehicle was left); it sets `quit` and calls on_second; only a third quits at once."""
    before = signal.getsignal(signal.SIGINT)
    calls = []
    with StopOnSignal(lambda: calls.append("first"), lambda: calls.append("second")) as sig:
        assert signal.getsignal(signal.SIGINT) != before
        os.kill(os.getpid(), signal.SIGINT)
        assert sig.stop.wait(5) and calls == ["first"] and not sig.quit.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert sig.quit.wait(5) and calls == ["first", "second"]
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            threading.Event().wait(5)  # the handler runs here at the latest
    assert calls == ["first", "second"]
    assert signal.getsignal(signal.SIGINT) == before


def test_outside_the_main_thread_no_handler_is_installed():
    before = signal.getsignal(signal.SIGINT)
    seen = {}

    def worker():
        with StopOnSignal(lambda: None) as sig:
            seen["handler"] = signal.getsignal(signal.SIGINT)
            seen["stop"] = sig.stop.is_set()

    t = threading.Thread(target=worker)
    t.start()
    t.join(5)
    assert seen == {"handler": before, "stop": False}
