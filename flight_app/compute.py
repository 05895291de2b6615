"""Where the heavy per-frame work runs, and the event loop's scheduling priority.

The event loop runs the setpoint pump and the monitor (every failsafe is judged on a pump tick), so
nothing heavy may take the CPU or the GIL from it. Worker threads keep the loop free of blocking
calls but not of the GIL: a worker that holds it and is preempted by other load keeps the loop's
thread waiting (measured: niced worker threads made the pump's p99 worse, see
:mod:`flight_app.threads`). So perception and mapping's reduction run in child processes
(:class:`ComputeProcess`, ``runtime.compute = "process"``), ``runtime.compute_nice`` steps below
the app, and the event loop's thread may take real-time priority (:func:`realtime_priority`,
``runtime.realtime_priority``; the systemd unit allows it). `flight-app bench pump --load 2` flies
the same mission with threads and then with processes and prints both.

A :class:`ComputeProcess` is one spawned child that runs picklable calls one at a time, in order.
It is called from a worker thread (:func:`flight_app.threads.run_sync`), which waits for the child
without holding the GIL. The child

* runs ``nice`` steps nicer than the app (and never inherits real-time priority),
* ends with the app: its loop ends when the pipe closes, which the kernel does when the app dies
  (``PR_SET_PDEATHSIG`` would not do: it fires when the *thread* that started the child ends, and
  worker threads come and go),
* logs as the app does (level, format, flight id, redaction; to stderr, not into the recording),
* is replaced after a crash: the call in flight raises :class:`ComputeCrashed`, the next call starts
  a fresh child (``generation`` + 1), whose state (:func:`put` / :func:`get`, e.g. loaded models)
  the caller installs again.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import multiprocessing
import os
import pickle
import signal
import threading
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from multiprocessing.shared_memory import SharedMemory
from typing import Any, TypeVar

from flight_app.errors import FlightAppError
from flight_app.logs import child_settings, configure_child, get_logger

T = TypeVar("T")

log = get_logger("compute")

_MIN_ARENA_BYTES = 1 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameters (malloc.h)
_STATE: dict[str, Any] = {}  # in a child: what its calls keep between them (see put / get)


class ComputeCrashed(FlightAppError, RuntimeError):
    """The child died during a call (killed, out of memory, a crash in native code) or overran the
    call's deadline (it is killed then)."""


class _Arena:
    """One shared-memory segment that carries a call's large buffers (numpy arrays, out of band:
    pickle protocol 5) one way; replaced by a larger one when a call needs more. The pipe carries
    the rest."""

    def __init__(self) -> None:
        self.shm: SharedMemory | None = None

    def reserve(self, size: int) -> SharedMemory:
        if self.shm is None or self.shm.size < size:
            self.release()
            self.shm = SharedMemory(create=True, size=max(size, _MIN_ARENA_BYTES))
        return self.shm

    def release(self) -> None:
        if self.shm is not None:
            self.shm.close()
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()
            self.shm = None


def _pack(obj: Any, arena: _Arena | None) -> tuple[bytes, str | None, list[tuple[int, int]]]:
    """``obj`` pickled with its large buffers copied into ``arena`` (in band without one); returns
    the pickle, the segment's name and each buffer's (offset, length) in it."""
    if arena is None:
        return pickle.dumps(obj, protocol=5), None, []
    buffers: list[pickle.PickleBuffer] = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
    if not buffers:
        return data, None, []
    raws = [b.raw() for b in buffers]
    shm = arena.reserve(sum(r.nbytes for r in raws))
    buf = shm.buf
    assert buf is not None  # open until released
    spans, offset = [], 0
    for r in raws:
        buf[offset : offset + r.nbytes] = r
        spans.append((offset, r.nbytes))
        offset += r.nbytes
    return data, shm.name, spans


class _Segments:
    """The segments the other side names, each opened once (a replaced arena has a new name)."""

    def __init__(self) -> None:
        self.open: dict[str, SharedMemory] = {}

    def buffers(self, name: str | None, spans: list[tuple[int, int]], *, copy: bool) -> list[Any]:
        """The buffers: copies (``copy``: the segment is overwritten by the next call) or read-only
        views, valid until the next call (a call's arguments in the child: no copy of a frame)."""
        if name is None:
            return []
        shm = self.open.get(name)
        if shm is None:
            self.close()
            shm = self.open[name] = SharedMemory(name=name)
        buf = shm.buf
        assert buf is not None  # open until closed
        if copy:
            return [bytearray(buf[o : o + n]) for o, n in spans]
        return [buf[o : o + n].toreadonly() for o, n in spans]

    def close(self) -> None:
        for shm in self.open.values():
            with contextlib.suppress(BufferError):  # a view still held: unmapped when it goes
                shm.close()
        self.open = {}


def _keep_freed_memory() -> None:
    """glibc's malloc in a child with a small heap gave each frame's temporaries back to the kernel
    and faulted them in again on the next frame (1,900 page faults, 12 ms for a reduction that
    takes 4 ms in the app's process): large blocks from the heap, kept when freed (up to what one
    frame's work peaks at, a few tens of MB). Not glibc: nothing to do."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)  # glibc's largest
        libc.mallopt(_M_TRIM_THRESHOLD, 256 << 20)


def _serve(buffers: list[Any], data: bytes, reply: _Arena) -> tuple[bytes, str | None, list[tuple[int, int]]]:
    """One call in the child, packed for the way back. Its locals (the views into the arguments'
    segment among them) end with it."""
    try:
        func, args = pickle.loads(data, buffers=buffers)
        out: tuple[str, Any] = ("ok", func(*args))
    except Exception as exc:  # the caller gets it; the child goes on
        out = ("error", exc)
    try:
        return _pack(out, reply)
    except Exception as exc:  # a result or an exception that does not pickle
        return _pack(("error", RuntimeError(f"{out[0]} that cannot be sent back: {exc}")), None)


def _child_main(conn: Connection, nice: int, log_settings: dict[str, Any]) -> None:
    """The child's loop: a call in, its result (or exception) out, until the pipe closes (the app
    ended or died: the kernel closes its end)."""
    # Ctrl-C (to the terminal's process group) is the app's to handle: it lands, and its children
    # keep perceiving and mapping meanwhile. SIGTERM stays deadly: multiprocessing terminates
    # daemonic children with it when the app exits without closing them.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice:
        os.nice(nice)
    _keep_freed_memory()
    configure_child(log_settings)
    segments, reply = _Segments(), _Arena()
    try:
        while True:
            try:
                data, name, spans = pickle.loads(conn.recv_bytes())
            except EOFError:
                return
            conn.send_bytes(pickle.dumps(_serve(segments.buffers(name, spans, copy=False), data, reply)))
    finally:
        segments.close()
        reply.release()


def put(key: str, value: Any) -> None:
    """In a child: keep ``value`` for later calls (lost when the child is replaced)."""
    _STATE[key] = value


def get(key: str) -> Any:
    """In a child: what :func:`put` kept; KeyError when this child has none."""
    return _STATE[key]


def child_priority() -> dict[str, Any]:
    """In a child: its pid, nice value and scheduling policy (what the tests and the logs read)."""
    return {"pid": os.getpid(), "nice": os.getpriority(os.PRIO_PROCESS, 0), "policy": os.sched_getscheduler(0)}


def warm_up(*modules: str) -> dict[str, Any]:
    """In a child: import ``modules`` now (not on the first frame); returns :func:`child_priority`."""
    for name in modules:
        importlib.import_module(name)
    return child_priority()


class ComputeProcess:
    """One child process for one kind of heavy work (``name``: "perception", "mapping")."""

    def __init__(self, name: str, *, nice: int = 10) -> None:
        self.name = name
        self.nice = nice
        self.generation = 0  # + 1 for each child started
        self.crashes = 0
        self._lock = threading.Lock()  # one call at a time
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._arena = _Arena()  # the arguments' buffers, this process -> the child
        self._segments = _Segments()  # the results' buffers, the child -> this process

    def start(self) -> int:
        """Start a child unless one runs; returns its ``generation``."""
        with self._lock:
            self._ensure()
            return self.generation

    @property
    def running(self) -> bool:
        return self._proc is not None

    def _ensure(self) -> Connection:
        if self._conn is None:
            ctx = multiprocessing.get_context("spawn")
            ours, theirs = ctx.Pipe()
            proc = ctx.Process(
                target=_child_main,
                args=(theirs, self.nice, child_settings()),
                name=f"flight-app-{self.name}",
                daemon=True,
            )
            proc.start()
            theirs.close()
            self._proc, self._conn = proc, ours
            self.generation += 1
        return self._conn

    def _lost(self, why: str) -> ComputeCrashed:
        """The child is gone or stuck: kill it; the next call starts another."""
        proc, conn = self._proc, self._conn
        self._proc = self._conn = None
        if conn is not None:
            conn.close()
        if proc is not None:
            proc.kill()
            proc.join(5.0)
        self._segments.close()
        self.crashes += 1
        log.error("compute.crashed", process=self.name, crashes=self.crashes, error=why)
        return ComputeCrashed(f"the {self.name} process {why}")

    def call(self, func: Callable[..., T], *args: Any, timeout_s: float | None = None) -> T:
        """Run ``func(*args)`` in the child and return its result (blocking: call it from a worker
        thread). ``func``, the arguments and the result must pickle (numpy arrays travel through
        shared memory: in the child, the arguments' arrays are read-only views valid for the call,
        so ``func`` copies what it keeps); the child's exceptions are raised here as they are. Past
        ``timeout_s`` the child is killed and :class:`ComputeCrashed` raised."""
        with self._lock:
            conn = self._ensure()
            try:
                conn.send_bytes(pickle.dumps(_pack((func, args), self._arena)))
                if not conn.poll(timeout_s):
                    raise self._lost(f"took longer than {timeout_s:g} s")
                data, name, spans = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError) as exc:
                code = None if self._proc is None else self._proc.exitcode
                raise self._lost(f"died (exit code {code}: {type(exc).__name__})") from exc
            status, value = pickle.loads(data, buffers=self._segments.buffers(name, spans, copy=True))
        if status == "error":
            raise value
        result: T = value
        return result

    def close(self) -> None:
        """Stop the child (after the call in flight) and free the shared memory."""
        with self._lock:
            proc, conn = self._proc, self._conn
            self._proc = self._conn = None
            if conn is not None:
                conn.close()  # the child's loop ends on EOF
            if proc is not None:
                proc.join(5.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join(5.0)
            self._segments.close()
            self._arena.release()


def realtime_refused(priority: int) -> str | None:
    """Why this process may not run a thread at ``SCHED_FIFO`` ``priority`` (None: it may). Tried in
    a throwaway thread, so nothing here changes (what the pre-flight check reports)."""
    if not hasattr(os, "SCHED_FIFO"):
        return "no SCHED_FIFO on this system"
    refused: list[str] = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            refused.append(exc.strerror or str(exc))

    t = threading.Thread(target=probe, name="realtime-probe")
    t.start()
    t.join()
    return refused[0] if refused else None


@contextlib.contextmanager
def realtime_priority(priority: int) -> Iterator[str]:
    """The calling thread (the event loop's) at ``SCHED_FIFO`` ``priority`` for the duration; 0
    leaves the scheduling as it is. Threads and processes started meanwhile get normal priority
    (``SCHED_RESET_ON_FORK``): only the loop is real-time. Without the right (CAP_SYS_NICE or
    ``LimitRTPRIO``) the loop runs at normal priority and the warning says so. Yields what was set."""
    if priority <= 0 or not hasattr(os, "SCHED_FIFO"):
        yield "normal (runtime.realtime_priority 0)" if priority <= 0 else "normal (no SCHED_FIFO here)"
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except OSError as exc:
        log.warning(
            "compute.realtime_refused",
            priority=priority,
            error=str(exc),
            hint="needs CAP_SYS_NICE or LimitRTPRIO (the systemd unit sets it); the loop runs at normal priority",
        )
        yield f"normal (SCHED_FIFO {priority} refused: {exc.strerror})"
        return
    log.info("compute.realtime", policy="SCHED_FIFO", priority=priority)
    try:
        yield f"SCHED_FIFO {priority}"
    finally:
        os.sched_setscheduler(0, before[0], before[1])
