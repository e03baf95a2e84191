"""Project errors. Library code raises these; only the CLI turns them into a
message and an exit code.

Exit codes: 1 for a failure at run time (no pattern found, link lost, mission
aborted), 2 for bad input (bad config file, impossible option values, missing
or unreadable files).
"""

from __future__ import annotations


class MarkercliError(Exception):
    """Base class: one clear line for the user, and the process exit code."""

    exit_code: int = 1

    def __init__(self, message: str, *, exit_code: int | None = None):
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code

    @property
    def lines(self) -> list[str]:
        """The message as the lines the CLI prints (one per problem)."""
        return str(self).splitlines() or [self.__class__.__name__]


class InputError(MarkercliError):
    """A missing, unreadable or impossible input (file, option value)."""

    exit_code = 2


class ConfigError(InputError):
    """A config file that does not validate: one line per problem."""

    def __init__(self, problems: list[str] | str):
        if isinstance(problems, str):
            problems = [problems]
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


class LinkError(MarkercliError):
    """The MAVLink link is dead, or never came up."""


class MissionError(MarkercliError):
    """The vehicle refused a command or the mission had to be aborted."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, `timeout`, docker stop, a batch system) turned into KeyboardInterrupt by
    :func:`markercli.cli.terminal.sigterm_as_ctrl_c`: it stops a command as Ctrl-C does, and the
    messages name what stopped it (:func:`stopped_by`)."""


def stopped_by(exc: BaseException | None) -> str:
    """What an interrupt was, for a message: 'SIGTERM' or 'Ctrl-C'."""
    return "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
