"""A perceptor that runs in a child process (:class:`~flight_app.compute.ComputeProcess`).

The models are built in the child by ``factory`` (a picklable zero-argument callable, e.g.
``functools.partial(build_perceptor, config, world)``) and stay there; each frame goes to the child
and its :class:`~flight_app.perception.types.Perception` comes back. Blocking like every perceptor
(:class:`~flight_app.perception.worker.PerceptionWorker` calls it from a worker thread). When the
child dies, that frame's call raises and the next one starts a fresh child with the models built
again and the vocabulary set again: a crash costs frames, not the flight.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from flight_app import compute
from flight_app.compute import ComputeProcess
from flight_app.perception.types import Perception, Perceptor
from flight_app.sources.frames import Frame

_KEY = "perceptor"


def _install(factory: Callable[[], Perceptor], vocabulary: Sequence[str] | None) -> dict[str, Any]:
    perceptor = factory()
    if vocabulary is not None:
        perceptor.set_vocabulary(vocabulary)
    compute.put(_KEY, perceptor)
    return {"name": perceptor.name, "describe": perceptor.describe(), **compute.child_priority()}


def _set_vocabulary(landmarks: Sequence[str]) -> None:
    compute.get(_KEY).set_vocabulary(landmarks)


def _perceive(frame: Frame) -> Perception:
    result: Perception = compute.get(_KEY).perceive(frame)
    return result


def _close() -> None:
    close = getattr(compute.get(_KEY), "close", None)
    if close is not None:
        close()


class ProcessPerceptor:
    def __init__(
        self, process: ComputeProcess, factory: Callable[[], Perceptor], *, frame_timeout_s: float = 5.0
    ) -> None:
        """Builds the models in the child now (seconds, minutes for a first TensorRT engine: no
        deadline; a bad manifest raises here). A frame that takes longer than ``frame_timeout_s``
        (a hung model or driver) costs the child: it is killed and the next frame starts another."""
        self.process = process
        self.factory = factory
        self.frame_timeout_s = frame_timeout_s
        self._vocabulary: tuple[str, ...] | None = None
        self._generation = 0
        self._child: dict[str, Any] = {}
        self._install()
        self.name = str(self._child["name"])

    def _install(self) -> None:
        self._generation = self.process.start()
        self._child = self.process.call(_install, self.factory, self._vocabulary)

    def _ready(self) -> None:
        if self.process.start() != self._generation:
            self._install()  # a fresh child after a crash: models and vocabulary again

    def set_vocabulary(self, landmarks: Sequence[str]) -> None:
        self._vocabulary = tuple(landmarks)
        self._ready()
        # Before arming, once: encoding the text may build an engine first, so no deadline here.
        self.process.call(_set_vocabulary, self._vocabulary)

    def perceive(self, frame: Frame) -> Perception:
        self._ready()
        return self.process.call(_perceive, frame, timeout_s=self.frame_timeout_s)

    def describe(self) -> dict[str, Any]:
        child = self._child
        return {**child["describe"], "process": {"pid": child["pid"], "nice": child["nice"]}}

    def close(self) -> None:
        if self.process.running and self.process.generation == self._generation:
            self.process.call(_close)
