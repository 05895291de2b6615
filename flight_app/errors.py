"""The root of every error the app raises on purpose.

A caller (the CLI, the service, a test) tells the app's own refusals from a bug by catching
:class:`FlightAppError`. Each subsystem defines its classes beside its code, all under this root:
``ConfigError`` (config), ``VehicleError`` (vehicle), ``FenceError`` and ``ActionParseError``
(safety), ``EndOfStream`` and ``SourceTimeout`` (sources), ``ComputeCrashed`` (the compute
child), ``PerceptionError`` with ``ManifestError``, ``StationError`` and ``ProtocolError``
(perception), :class:`PlanningError` with ``LlmError`` and ``ClauseError`` (planning),
``RecordingError`` (recording), ``MissionEnded`` (the flight runner's
signal that the mission is over), ``ConformanceError`` (the vehicle test kit). Errors that are also
a kind of bad value keep ``ValueError`` as a second base, so existing ``except ValueError`` holds.
"""

from __future__ import annotations


class FlightAppError(Exception):
    """An error the app raises on purpose, with a message meant for the operator."""


class PlanningError(FlightAppError):
    """A planner could not answer: the LLM endpoint failed (``LlmError``) or an instruction clause
    could not be read (``ClauseError``)."""
