"""Replay a recorded flight (or a converted tlog) through a fresh Companion, as fast as the CPU allows.

Reading: :func:`read_recording` accepts only files written by
:mod:`companion.recorder` (the ``companion`` metadata record, see
:mod:`companion.topics`) and reads a truncated file (a crash, SIGKILL, full
disk) up to its last complete chunk.

Replaying: the inbound raw frames (``/mavlink/in``) are decoded with
:func:`companion.link.decode_frames` and fed through a :class:`ReplayLink`
(the same ``drain / send / heartbeat_tick / wait_readable`` interface as
:class:`companion.link.MavlinkLink`) to a new :class:`~companion.core.Companion`
on a simulated clock: loop turn *k* happens at the recorded tick time
``t_k`` after exactly the recorded number of inbound messages, and
``Companion.tick(t_k)`` runs when it is due, as in the live loop. Without
recorded ticks (a converted tlog) a turn follows every distinct receive time
and idle gaps get a turn every 20 ms (the live loop's poll period).

With the recorded graph, target and settings, every outbound frame except
the 1 Hz companion HEARTBEAT equals the recorded one byte for byte, ignoring
the MAVLink sequence number (byte 4 of a v2 frame) and the CRC that covers
it: heartbeats go out on loop turns that are not ticks, so the replay's
sequence numbers are offset from the live ones. With another graph or
settings, :meth:`ReplayResult.summary` says where the plans differ.

Modules
-------
* :mod:`~companion.replay.recording`: :func:`read_recording`, :class:`Recording`;
* :mod:`~companion.replay.run`: :class:`ReplayLink`, the loop turns and :func:`run_replay`;
* :mod:`~companion.replay.compare`: :func:`replay`, :class:`ReplayResult`, :func:`normalized`;
* :mod:`~companion.replay.tlog`: :func:`convert` (``companion convert``), :class:`ConvertResult`.
"""

from companion.errors import RecordingError
from companion.replay.compare import ReplayResult, normalized, replay
from companion.replay.recording import Recording, read_recording
from companion.replay.run import ReplayLink, run_replay, turns_for
from companion.replay.tlog import ConvertResult, convert

__all__ = ["RecordingError", "Recording", "ReplayLink", "ReplayResult", "ConvertResult", "read_recording",
           "replay", "run_replay", "convert", "normalized", "turns_for"]
