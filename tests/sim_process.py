"""`markercli sim` as an external vehicle process, for tests that fly it with `fly --sitl`."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def markercli_sim(cmd: list[str], world: Path, port: int, speedup: str, duration_s: int = 400
                  ) -> Iterator[subprocess.Popen]:
    """`markercli sim --world WORLD --out udpout:127.0.0.1:PORT --speedup S --no-camera` running;
    stopped with Ctrl-C (killed if it does not end in 10 s) on exit. cmd: how to run markercli."""
    vehicle = subprocess.Popen(cmd + ["sim", "--world", str(world), "--out", f"udpout:127.0.0.1:{port}",
                                      "--speedup", speedup, "--no-camera", "--duration-s", str(duration_s)],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        yield vehicle
    finally:
        vehicle.send_signal(signal.SIGINT)
        try:
            vehicle.wait(10)
        except subprocess.TimeoutExpired:
            vehicle.kill()
