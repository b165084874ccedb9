"""One error root for the planning library; each subclass says what to do."""

from __future__ import annotations


class CpgError(Exception):
    """Root of every error raised on purpose by :mod:`cpgplan`."""


class ConfigError(CpgError):
    """A configuration or airspace file is malformed.

    The message always names the file and the offending field, so the CLI can
    print it as one line.
    """

    def __init__(self, source: str, field: str, problem: str):
        self.source = str(source)
        self.field = field
        self.problem = problem
        super().__init__(f"{self.source}: {field}: {problem}")


class GraphFileError(CpgError):
    """A stored graph cannot be used (truncated, corrupted, wrong version)."""

    def __init__(self, path: str, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class AirspaceMismatchError(GraphFileError):
    """The stored graph was built for another airspace or other Σ settings."""


class PoseError(CpgError):
    """A start or goal pose is unusable (outside the domain, inside a zone)."""
