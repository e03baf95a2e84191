"""Where the simulator's time goes: cProfile of one mission, grouped by job.

Used by bench/sim_speed.py. Each function's own time (cProfile tottime) goes to the group
of its file (physics, render, MAVLink, detect, ...). Functions that belong to no group
(numpy, OpenCV and PyBullet built-ins, markercli.frames helpers) are charged to their
callers, in proportion to the time spent on each call edge, so `warpPerspective` counts as
render and `stepSimulation` as physics.
"""

from __future__ import annotations

import cProfile
import pstats

#: (group, path fragments) in match order
GROUPS = (
    ("physics + flight control", ("sim/dynamics.py", "sim/control.py", "sim/autopilot", "sim/auto_mission.py",
                                  "sim/yaw.py", "sim/rc.py", "sim/sensors.py", "sim/wind.py", "sim/copter_params.py",
                                  "sim/ap_types.py")),
    ("render (camera)", ("sim/render_fast.py", "sim/camera.py", "sim/world.py", "sim/textures.py")),
    ("MAVLink (endpoint)", ("sim/mavlink_endpoint.py", "sim/telemetry.py", "sim/udp_link.py",
                            "sim/mission_protocol.py", "sim/param_protocol.py", "markercli/mavlink", "pymavlink",
                            "socket.py")),
    ("detect", ("markercli/detect.py", "markercli/dictionaries.py")),
    ("runner + bench loop", ("sim/runner.py", "bench/sim_speed.py")),
)


def _group_of_file(path: str) -> str | None:
    p = path.replace("\\", "/")
    for name, parts in GROUPS:
        if any(x in p for x in parts):
            return name
    return None


def grouped(stats: pstats.Stats) -> dict[str, float]:
    """Seconds of own time per group (plus 'other')."""
    raw = stats.stats  # func -> (cc, nc, tt, ct, callers{caller: (cc, nc, tt, ct)})
    memo: dict = {}

    def shares(func, depth=0) -> dict[str, float]:
        """How one second of `func`'s own time splits over the groups."""
        if func in memo:
            return memo[func]
        g = _group_of_file(func[0])
        if g is not None:
            memo[func] = {g: 1.0}
            return memo[func]
        memo[func] = {"other": 1.0}          # provisional (cycles)
        callers = raw.get(func, (0, 0, 0, 0, {}))[4]
        total = sum(edge[2] for edge in callers.values())
        if depth > 20 or not callers or total <= 0:
            return memo[func]
        out: dict[str, float] = {}
        for caller, edge in callers.items():
            for name, frac in shares(caller, depth + 1).items():
                out[name] = out.get(name, 0.0) + frac * edge[2] / total
        memo[func] = out
        return out

    totals: dict[str, float] = {}
    for func, (_cc, _nc, tt, _ct, _callers) in raw.items():
        for name, frac in shares(func).items():
            totals[name] = totals.get(name, 0.0) + tt * frac
    return totals


def profile_call(fn, *args, **kwargs):
    """(result of fn, grouped seconds, total profiled seconds, top functions [(name, tottime)])."""
    pr = cProfile.Profile()
    pr.enable()
    try:
        result = fn(*args, **kwargs)
    finally:
        pr.disable()
    st = pstats.Stats(pr)
    groups = grouped(st)
    top = sorted(((f"{func[2]} ({func[0].rsplit('/', 1)[-1]}:{func[1]})", v[2]) for func, v in st.stats.items()),
                 key=lambda x: -x[1])[:12]
    return result, groups, sum(groups.values()), top
