"""The child processes for heavy work (real spawned processes, real shared memory) and the event
loop's real-time priority: results and exceptions come back as they are, a child that dies or hangs
is replaced, it runs nicer and never real-time, it ends with the app, and the ONNX perceptor in a
child gives what it gives in this process."""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from flight_app import compute
from flight_app.compute import ComputeCrashed, ComputeProcess, realtime_priority
from flight_app.mapping.geometry import Intrinsics
from flight_app.perception.in_child import ProcessPerceptor
from flight_app.perception.onnx_models import OnnxPerceptor
from flight_app.sources.frames import Frame
from flight_app.testing.models import write_tiny_models


def _scaled(a: np.ndarray, k: float) -> dict[str, object]:
    return {"scaled": a * k, "pid": os.getpid(), "shape": a.shape}


def _fail(message: str) -> None:
    raise ValueError(message)


def _die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def _unpicklable() -> object:
    return threading.Lock()


def _policy_of_a_new_thread() -> int:
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0)))
    t.start()
    t.join()
    return out[0]


@pytest.fixture
def proc():
    p = ComputeProcess("test", nice=5)
    yield p
    p.close()


def test_results_and_large_arrays_come_back_exactly(proc):
    small = np.arange(10, dtype=np.int64)
    big = np.random.default_rng(0).random((1200, 1000))  # 9.6 MB: past the first arena, which grows
    for a in (small, big, big[::2, ::3]):  # a strided view travels as its copy
        r = proc.call(_scaled, a, 2.0)
        assert r["shape"] == a.shape and np.array_equal(r["scaled"], a * 2.0)
        assert r["scaled"].flags.writeable  # the caller owns what came back
    assert r["pid"] != os.getpid() and proc.generation == 1


def test_the_childs_exception_is_raised_here_and_the_child_goes_on(proc):
    pid = proc.call(compute.child_priority)["pid"]
    with pytest.raises(ValueError, match="no vocabulary"):
        proc.call(_fail, "no vocabulary")
    with pytest.raises(RuntimeError, match="cannot be sent back"):
        proc.call(_unpicklable)
    assert proc.call(compute.child_priority)["pid"] == pid and proc.crashes == 0


def test_a_dead_child_is_reported_and_replaced(proc):
    first = proc.call(compute.child_priority)["pid"]
    with pytest.raises(ComputeCrashed, match="died"):
        proc.call(_die)
    assert proc.crashes == 1 and not proc.running
    second = proc.call(compute.child_priority)["pid"]
    assert second != first and proc.generation == 2


def test_a_hung_child_is_killed_at_the_deadline(proc):
    first = proc.call(compute.child_priority)["pid"]
    t0 = time.monotonic()
    with pytest.raises(ComputeCrashed, match=r"longer than 0\.5 s"):
        proc.call(time.sleep, 30.0, timeout_s=0.5)
    assert time.monotonic() - t0 < 10.0  # not the 30 s the call would have taken
    with pytest.raises(ProcessLookupError):
        os.kill(first, 0)  # gone
    assert proc.call(compute.child_priority)["pid"] != first


def test_the_child_runs_nicer_and_its_threads_at_normal_priority_under_a_realtime_loop():
    p = ComputeProcess("nice", nice=7)
    try:
        with realtime_priority(10) as what:
            if what == "SCHED_FIFO 10":  # this user may (root, CAP_SYS_NICE or LimitRTPRIO)
                assert os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
                assert _policy_of_a_new_thread() == os.SCHED_OTHER  # only the loop's thread
            else:
                assert what.startswith("normal (SCHED_FIFO 10 refused")
            child = p.call(compute.child_priority)  # started from a real-time thread
        assert child["nice"] == os.getpriority(os.PRIO_PROCESS, 0) + 7 and child["policy"] == os.SCHED_OTHER
        assert os.sched_getscheduler(0) == os.SCHED_OTHER  # restored
    finally:
        p.close()
    with realtime_priority(0) as what:
        assert what.startswith("normal") and os.sched_getscheduler(0) == os.SCHED_OTHER


def test_close_ends_the_child_and_frees_the_shared_memory():
    p = ComputeProcess("close")
    pid = p.call(_scaled, np.ones(1000), 1.0)["pid"]
    assert p._arena.shm is not None
    segment = Path("/dev/shm", p._arena.shm.name.lstrip("/"))  # where Linux keeps POSIX shared memory
    assert segment.exists()
    p.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    assert not segment.exists()


_KILLED_APP = """
import sys, time
from flight_app import compute
from flight_app.compute import ComputeProcess
p = ComputeProcess("orphan")
print(p.call(compute.child_priority)["pid"], flush=True)
time.sleep(60)
"""


def test_the_child_ends_when_the_app_is_killed():
    with subprocess.Popen([sys.executable, "-c", _KILLED_APP], stdout=subprocess.PIPE, text=True) as app:
        assert app.stdout is not None
        child = int(app.stdout.readline())
        app.kill()  # SIGKILL: no cleanup in the app
        app.wait(10)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            if Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                return  # exited; its new parent has not reaped it yet
        except FileNotFoundError:
            return  # exited and reaped
        time.sleep(0.1)
    os.kill(child, signal.SIGKILL)
    pytest.fail("the child outlived the killed app by 10 s")


_CRASHED_APP = """
from flight_app import compute
from flight_app.compute import ComputeProcess
p = ComputeProcess("never-closed")
p.call(compute.child_priority)
raise SystemExit(3)  # an app that ends on an error path, without closing its child
"""


def test_an_app_that_ends_without_closing_its_child_still_exits():
    # multiprocessing ends daemonic children at exit with SIGTERM: a child that ignored it hung the exit.
    proc = subprocess.run([sys.executable, "-c", _CRASHED_APP], timeout=60, capture_output=True, check=False)
    assert proc.returncode == 3


INTR = Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)


def _frame(seq: int) -> Frame:
    rng = np.random.default_rng(seq)
    return Frame(seq, 0.0, rng.integers(0, 255, (480, 640, 3), np.uint8), np.zeros((480, 640), np.float32), INTR)


def test_the_onnx_perceptor_in_a_child_matches_it_in_this_process_and_survives_a_crash(tmp_path):
    manifest = write_tiny_models(tmp_path)
    here = OnnxPerceptor(manifest, providers=("cpu",))
    p = ComputeProcess("perception")
    try:
        there = ProcessPerceptor(p, functools.partial(OnnxPerceptor, manifest, providers=("cpu",)))
        for q in (here, there):
            q.set_vocabulary(["red brick building", "radio tower"])
        assert there.name == "onnx" and there.describe()["process"]["nice"] == os.getpriority(os.PRIO_PROCESS, 0) + 10

        def same(a, b):
            assert [(i.label, i.phrase, i.box_xyxy_px) for i in a.instances] == [
                (i.label, i.phrase, i.box_xyxy_px) for i in b.instances
            ]
            assert all(np.array_equal(x.mask, y.mask) for x, y in zip(a.instances, b.instances, strict=True))

        frame = _frame(1)
        expected = here.perceive(frame)
        assert len(expected.instances) == 1
        same(there.perceive(frame), expected)
        os.kill(there.describe()["process"]["pid"], signal.SIGKILL)
        with pytest.raises(ComputeCrashed):
            there.perceive(frame)
        # The next frame: a fresh child, the models built again and the vocabulary set again.
        same(there.perceive(frame), expected)
        assert p.generation == 2
        there.close()
    finally:
        p.close()


def test_the_check_says_whether_the_loop_gets_its_priority(monkeypatch):
    from flight_app.config import AppConfig
    from flight_app.flight.preflight import _runtime_item

    normal = _runtime_item(AppConfig(runtime={"realtime_priority": 0}))
    assert normal.status == "PASS" and "normal scheduling" in normal.detail
    asked = AppConfig(runtime={"realtime_priority": 20})
    here = _runtime_item(asked)  # this machine: either permitted or refused, and said so
    assert (here.status, "permitted" in here.detail) in {("PASS", True), ("WARN", False)}

    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)  # an unprivileged user without LimitRTPRIO
    refused = _runtime_item(asked)
    assert refused.status == "WARN" and "SCHED_FIFO 20 refused (Operation not permitted)" in refused.detail
    with realtime_priority(20) as what:  # the flight goes on at normal priority
        assert what == "normal (SCHED_FIFO 20 refused: Operation not permitted)"


class _HangingPerceptor:
    """Loads, then never answers a frame (a hung model or driver)."""

    name = "hanging"

    def set_vocabulary(self, landmarks):
        pass

    def perceive(self, frame):
        time.sleep(60)

    def describe(self):
        return {"backend": "hanging"}


def test_a_hung_frame_becomes_an_empty_result_and_a_fresh_child():
    from flight_app.perception.worker import PerceptionWorker

    p = ComputeProcess("perception")
    try:
        worker = PerceptionWorker(ProcessPerceptor(p, _HangingPerceptor, frame_timeout_s=0.5))
        t0 = time.monotonic()
        result = worker.perceive(_frame(1))
        assert time.monotonic() - t0 < 10.0 and result.instances == ()
        assert "longer than 0.5 s" in result.note and worker.errors == 1
        assert worker.perceptor.describe()["backend"] == "hanging" and p.crashes == 1
    finally:
        p.close()
