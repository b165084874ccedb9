"""One error root for the companion; each subclass says what to do."""

from __future__ import annotations

from cpgplan.errors import CpgError


class CompanionError(Exception):
    """Root of every error raised on purpose by :mod:`companion`."""


class LinkError(CompanionError):
    """A MAVLink connection cannot be opened or used."""


class GraphMismatchError(CompanionError):
    """The stored graph does not belong to the configured airspace: refuse to fly."""


class FrameError(CompanionError):
    """Telemetry cannot be turned into a pose or setpoint (missing or unknown fields)."""


class SimError(CompanionError):
    """The simulator was configured with values it cannot fly."""


class RecordingError(CompanionError):
    """A file is not a readable companion recording; the message says what it is and what to do."""


__all__ = ["CompanionError", "LinkError", "GraphMismatchError", "FrameError", "SimError", "RecordingError", "CpgError"]
