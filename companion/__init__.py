"""companion: the MAVLink replanning loop that flies a CPG trajectory.

Data flows one way: telemetry → frames → replanner → (cpgplan query) →
trajectory → streamer → MAVLink. Only :mod:`companion.link` imports pymavlink;
everything else speaks the typed messages of :mod:`companion.messages`.
"""

from companion.errors import CompanionError

__all__ = ["CompanionError"]
