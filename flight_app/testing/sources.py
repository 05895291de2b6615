"""Frame-source wrappers for fault injection: ``SourceWrapper(inner)`` passes everything through;
a subclass overrides :meth:`read` to stall, crash or act at the n-th frame (kill a process, stop a
ground station), the way the camera or its host would fail in flight."""

from __future__ import annotations

from flight_app.sources.frames import Frame, FrameSource


class SourceWrapper:
    def __init__(self, inner: FrameSource) -> None:
        self.inner = inner

    async def __aenter__(self) -> SourceWrapper:
        await self.inner.__aenter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.inner.__aexit__(*exc)

    async def read(self) -> Frame:
        return await self.inner.read()
