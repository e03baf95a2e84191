"""Running a study's tasks: local worker processes, or Ray. One run per task, results as they finish.

Both executors call ``run_fn(task) -> dict`` (a function importable by name,
e.g. ``sim.lockstep.run_one``) through :func:`call_safely`, so an exception
inside a run becomes that run's failed row (``error`` = the reason) and the
study goes on. A worker process that dies (segfault, killed) fails only the
run it held; the pool starts a new worker. ``on_row(index, row)`` is called
in the calling process as each run finishes; KeyboardInterrupt stops every
worker at once and returns "interrupted" (finished rows were already handed
to on_row).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from multiprocessing.connection import wait

from markercli.errors import InputError

RunFn = Callable[[dict], dict]
OnRow = Callable[[int, dict], None]


def call_safely(run_fn: RunFn, task: dict) -> dict:
    """run_fn(task), or a failed row naming the exception (and where it was raised)."""
    try:
        return run_fn(task)
    except Exception as exc:  # noqa: BLE001 - any failure of one run is that run's result
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return failed_row(f"{type(exc).__name__}: {exc} ({where.filename.rsplit('/', 1)[-1]}:{where.lineno})")


def failed_row(reason: str) -> dict:
    """The row of a run that crashed instead of flying to an outcome."""
    return {"success": False, "final_state": "ERROR", "reason": reason, "error": reason}


# ---------------------------------------------------------------------------
# local processes
# ---------------------------------------------------------------------------


def _worker(conn, run_fn: RunFn) -> None:
    """A pool process: (index, task) in, (index, row) out, until None. Ctrl-C is the parent's job."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        msg = conn.recv()
        if msg is None:
            return
        index, task = msg
        conn.send((index, call_safely(run_fn, task)))


class _Slot:
    """One worker process and the run it is busy with (None: idle)."""

    def __init__(self, ctx, run_fn: RunFn):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, run_fn), daemon=True, name="markercli-sweep")
        self.proc.start()
        child.close()
        self.busy: int | None = None

    def stop(self, force: bool) -> None:
        if not force and self.proc.is_alive():
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.proc.join(timeout=5.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=5.0)
        self.conn.close()


def _reply(slot: _Slot) -> tuple[int, dict] | None:
    """The (index, row) the slot's worker sent, or None (nothing yet, or it died: EOF)."""
    try:
        return slot.conn.recv() if slot.conn.poll() else None
    except (EOFError, OSError):
        return None


class Feed:
    """The (index, task) pairs, taken one at a time from an iterable (a study's plan is made as it
    is handed out, never all at once), with a look-ahead."""

    def __init__(self, tasks: Iterable[tuple[int, dict]]):
        self._it = iter(tasks)
        self._buf: deque = deque()

    def ahead(self, n: int) -> int:
        """How many pairs are left, counting at most `n`."""
        while len(self._buf) < n:
            nxt = next(self._it, None)
            if nxt is None:
                break
            self._buf.append(nxt)
        return len(self._buf)

    def take(self) -> tuple[int, dict] | None:
        return self._buf.popleft() if self.ahead(1) else None


def run_local(run_fn: RunFn, tasks: Iterable[tuple[int, dict]], workers: int, on_row: OnRow) -> str:
    """Run (index, task) pairs on `workers` spawned processes; "done" or "interrupted".
    `tasks` is read as workers become free (it may be a generator)."""
    if workers < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    ctx = mp.get_context("spawn")  # no fork of a parent with threads (rich's progress bar)
    todo = Feed(tasks)
    slots = [_Slot(ctx, run_fn) for _ in range(todo.ahead(workers))]
    force = True
    try:
        while todo.ahead(1) or any(s.busy is not None for s in slots):
            for s in slots:
                if s.busy is None and (item := todo.take()) is not None:
                    s.busy, task = item
                    s.conn.send((s.busy, task))
            busy = [s for s in slots if s.busy is not None]
            ready = wait([s.conn for s in busy] + [s.proc.sentinel for s in busy], timeout=1.0)
            for i, s in enumerate(slots):
                if s.busy is None or (s.conn not in ready and s.proc.sentinel not in ready):
                    continue
                reply = _reply(s)
                if reply is not None:
                    s.busy = None
                    on_row(*reply)
                elif not s.proc.is_alive() or s.proc.sentinel in ready:
                    index, s.busy = s.busy, None
                    s.proc.join(timeout=5.0)
                    code = s.proc.exitcode
                    s.stop(force=True)
                    slots[i] = _Slot(ctx, run_fn)
                    on_row(index, failed_row(f"the worker process died (exit code {code})"))
        force = False
        return "done"
    except KeyboardInterrupt:
        return "interrupted"
    finally:
        for s in slots:
            s.stop(force)


# ---------------------------------------------------------------------------
# Ray
# ---------------------------------------------------------------------------


#: Ray's own switch for a single-machine runtime: its node address is then 127.0.0.1 and its
#: servers listen on loopback only (read when ray is imported, and by the processes it starts)
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def _ray(local_only: bool = False):
    if local_only and "ray" not in sys.modules:
        os.environ.setdefault(LOCAL_ONLY_ENV, "0")
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray: pip install 'markercli[ray]'") from None
    return ray


def connect_ray(address: str, num_cpus: int | None = None) -> bool:
    """Join the Ray runtime at `address`, or with "auto" join a running local one or start one
    on 127.0.0.1 only. Returns True if this call started or joined it (and should shut it down)."""
    ray = _ray(local_only=address == "auto")
    if ray.is_initialized():
        return False
    if address != "auto":
        _check_reachable(address)
    opts = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR",
                configure_logging=True)
    try:
        if address == "auto":
            try:
                ray.init(address="auto", **opts)
            except ConnectionError:  # no runtime running here: start one, loopback only
                ray.init(num_cpus=num_cpus, _node_ip_address="127.0.0.1", **opts)
        else:
            ray.init(address=address, **opts)
    except Exception as exc:  # noqa: BLE001 - Ray raises many kinds for a bad or absent cluster
        raise InputError(f"cannot reach a Ray runtime at '{address}': {exc}".splitlines()[0]) from None
    return True


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """InputError at once if nothing accepts TCP connections at a Ray address (HOST:PORT or
    ray://HOST:PORT); ray.init itself retries for minutes."""
    import socket

    hostport = address.split("://", 1)[-1].rstrip("/")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray {address}: expected auto, HOST:PORT (the head's GCS, 6379) or ray://HOST:10001")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as sock:
            first = _http2_answer(sock)
    except OSError as exc:
        raise InputError(f"--ray {address}: no Ray head answers there ({exc.strerror or exc})") from None
    if not _is_http2_settings(first):
        # ray.init would retry against it for minutes, printing Ray's own lines: a web server, ssh ...
        raise InputError(f"--ray {address}: what answers there is not a Ray head (no gRPC server: "
                         f"{_shown_bytes(first)})")


#: an HTTP/2 client's first bytes: the connection preface and an empty SETTINGS frame (RFC 9113 3.4)
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
#: an HTTP/2 frame header is 9 bytes; byte 3 is the frame type, 4 = SETTINGS
FRAME_HEADER_BYTES = 9
SETTINGS_FRAME = 4


def _http2_answer(sock) -> bytes:
    """The first frame header a server sends back to :data:`HTTP2_PREFACE` (fewer bytes if it closes).
    A Ray head's GCS (and a Ray Client server) is a gRPC server: it answers with its SETTINGS frame."""
    sock.sendall(HTTP2_PREFACE)
    data = b""
    while len(data) < FRAME_HEADER_BYTES:
        chunk = sock.recv(FRAME_HEADER_BYTES - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _is_http2_settings(header: bytes) -> bool:
    return len(header) == FRAME_HEADER_BYTES and header[3] == SETTINGS_FRAME


def _shown_bytes(data: bytes) -> str:
    if not data:
        return "it closed the connection"
    return f"it answered {data[:FRAME_HEADER_BYTES].decode('ascii', 'replace')!r}"


def run_ray(run_fn: RunFn, tasks: Iterable[tuple[int, dict]], address: str, on_row: OnRow,
            num_cpus: int | None = None) -> str:
    """Run the tasks as Ray tasks (one CPU each); "done" or "interrupted". At most a few tasks per
    CPU of the cluster are submitted at a time (`tasks` may be a generator of millions)."""
    ray = _ray(local_only=address == "auto")
    owned = connect_ray(address, num_cpus)
    remote = ray.remote(num_cpus=1, max_retries=0)(call_safely)
    window = max(8, 4 * int(ray.cluster_resources().get("CPU", 1)))
    todo = Feed(tasks)
    pending: dict = {}
    try:
        while pending or todo.ahead(1):
            while len(pending) < window and (item := todo.take()) is not None:
                pending[remote.remote(run_fn, item[1])] = item[0]
            done, _ = ray.wait(list(pending), num_returns=min(len(pending), 8), timeout=1.0)
            for ref in done:
                index = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a crashed Ray worker fails its run only
                    row = failed_row(f"Ray: {type(exc).__name__}: {str(exc).splitlines()[0]}")
                on_row(index, row)
        return "done"
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref, force=True)
        return "interrupted"
    finally:
        if owned:
            ray.shutdown()
