"""What `markercli fly` keeps of a flight besides the log rows: the log's failures, a vehicle's
reboot, and the end of the record (summary.json, flight.png), for :class:`markercli.fly.FlyMission`.

The log is the least important thing in a flight: nothing here raises for a file that cannot
be written. The first failure is handed to the mission controller as an error of the runner's
own work (it then flies ``on_abort``, by default ``hold``: a mission whose record is lost is not
flown on, and the safe action is flown whether it is logged or not); summary.json then says
``log_complete: false`` and why (``log_problems``). It takes the room the log kept free for it
(:data:`markercli.flight_log.RESERVE_BYTES`); if even that fails, a note says so on stderr.
"""

from __future__ import annotations

from typing import Callable

from markercli import survey as surveymod
from markercli.errors import MarkercliError
from markercli.flight_log import FlightLog
from markercli.missions import write_wpl


class FlightOutputs:
    """The runner's record keeping. log: the FlightLog; link: the VehicleLink (its ``tlog_problem()``
    and ``rebooted``, when it has them); note: prints a line for the user."""

    def __init__(self, log: FlightLog, link, note: Callable[[str], None]):
        self.log = log
        self.link = link
        self.note = note
        self._failed = False
        self._reboot_noted = False

    def trouble(self) -> str | None:
        """Once, when the flight log first fails to be written: the error that ends the mission."""
        if self._failed:
            return None
        tlog = getattr(self.link, "tlog_problem", lambda: None)()
        if tlog:
            self.log.add_problem(tlog)
        problems = self.log.problems
        if not problems:
            return None
        self._failed = True
        self.note(f"warning: the flight log is incomplete from here on: {problems[0]}")
        return f"the flight log cannot be written ({problems[0]})"

    def write_plan(self, items, k: int) -> None:
        """plan.waypoints (plan_K.waypoints for the K-th plan); a failed write is a log problem."""
        pp = self.log.plan_path
        path = pp if k == 1 else pp.with_name(f"{pp.stem}_{k}{pp.suffix}")
        try:
            write_wpl(path, list(items))
        except (OSError, MarkercliError) as exc:
            self.log.add_problem(f"cannot write {path.name}: {getattr(exc, 'strerror', None) or exc}")

    def write_survey(self, summary: dict, survey) -> None:
        """A survey (markercli.survey.Survey): survey.geojson and survey.csv in the log folder, and
        summary.json's survey block (with the files written); a failed write is a log problem."""
        markers = survey.markers()
        block = summary["survey"] = survey.summary(markers)
        try:
            block["files"] = [p.name for p in surveymod.write(self.log.dir, markers)]
        except (OSError, MarkercliError) as exc:
            self.log.add_problem(f"cannot write the survey files: {getattr(exc, 'strerror', None) or exc}")

    def reboot_seen(self, state: str) -> None:
        """The link saw the vehicle reboot (VehicleLink.rebooted): say so once and log it."""
        rb = getattr(self.link, "rebooted", None)
        if rb is None or self._reboot_noted:
            return
        self._reboot_noted = True
        self.note(f"the vehicle rebooted in {state} (its boot clock went back from "
                  f"{rb['boot_clock_before_s']:.1f} s to {rb['boot_clock_after_s']:.1f} s): it is treated as "
                  "lost; no commands are sent to the rebooted vehicle")
        self.log.event({"t_s": self.link.now(), "state": state, "vehicle_rebooted": rb})

    def reboot_summary(self, summary: dict, reason: str) -> str:
        """A rebooted vehicle: summary.json says so (vehicle_rebooted, the reason), and where the vehicle
        was left is its last known state before. Returns the reason (changed only after a reboot)."""
        rb = getattr(self.link, "rebooted", None)
        if rb is None:
            return reason
        summary["vehicle_rebooted"] = rb
        if summary.get("vehicle_left"):
            summary["vehicle_left"]["note"] = "last known before the vehicle rebooted"
        summary["reason"] = (f"vehicle rebooted (its boot clock went back from {rb['boot_clock_before_s']:.1f} s "
                             f"to {rb['boot_clock_after_s']:.1f} s): treated as a lost link, no commands were "
                             f"sent to the rebooted vehicle; {reason}")
        return summary["reason"]

    def close_and_write(self, summary: dict, plot: Callable[[], object]) -> None:
        """Close the log, add log_complete (and log_problems) to `summary`, write summary.json, then
        flight.png with `plot()` (its error is added to the summary, rewritten)."""
        self.trouble()  # a .tlog problem not seen in flight
        self.log.close()
        problems = self.log.problems
        summary["log_complete"] = not problems
        if problems:
            summary["log_problems"] = problems
            self.note(f"warning: the flight log in {self.log.dir} is incomplete: {'; '.join(problems)}")
        try:
            self.log.write_summary(summary)
        except (OSError, MarkercliError) as exc:
            summary["summary_error"] = str(getattr(exc, "strerror", None) or exc)
            self.note(f"error: {self.log.summary_path} could not be written ({summary['summary_error']}); "
                      "the result printed is all there is")
            return
        try:
            plot()
        except Exception as exc:  # noqa: BLE001 - a plot must never hide the flight's result
            summary["plot_error"] = str(exc)
            try:
                self.log.write_summary(summary)
            except (OSError, MarkercliError):
                pass  # the summary without the plot's error stays
