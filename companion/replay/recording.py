"""Reading a companion recording: :class:`Recording` and :func:`read_recording`.

Only files written by :mod:`companion.recorder` or ``companion convert`` are read (the
``companion`` metadata record, see :mod:`companion.topics`); a truncated file (a crash, SIGKILL, a
full disk) is read up to its last complete chunk. Times are integer ns on the recording's loop
clock; frames are the raw MAVLink bytes as received and sent.
"""

from __future__ import annotations

import dataclasses
import json
import struct
from dataclasses import dataclass

from companion.link.framing import decode_frames
from companion import messages as M
from companion import topics as T
from companion.errors import RecordingError
from companion.settings import CompanionSettings
from cpgplan.poses import Pose2D, Pose3D


@dataclass
class Recording:
    """What a companion MCAP holds. Times are integer ns on the recording's loop clock."""

    path: str
    metadata: dict
    airspace: dict | None
    inbound: list  # (t_ns, raw frame) in receive order
    outbound: list  # (t_ns, raw frame) in send order
    ticks: list  # (t_ns, inbound messages delivered before the tick)
    json: dict  # topic -> list of (t_ns, decoded JSON)
    topics: dict  # topic -> message count
    truncated: bool = False  # the file ended inside a record (crash): read up to the last complete chunk
    problem: str = ""

    @property
    def target(self) -> Pose2D | Pose3D | None:
        t = self.metadata.get("target")
        if not t:
            return None
        e, n, psi, *up_gamma = json.loads(t)
        return Pose3D(e, n, up_gamma[0], psi, up_gamma[1]) if up_gamma else Pose2D(e, n, psi)

    @property
    def settings(self) -> CompanionSettings | None:
        s = self.metadata.get("settings")
        if not s:
            return None
        known = {f.name for f in dataclasses.fields(CompanionSettings)}
        return CompanionSettings(**{k: v for k, v in json.loads(s).items() if k in known})

    def envelopes(self) -> list:
        """Inbound frames decoded exactly as the live link decoded them (undecodable ones dropped)."""
        out = []
        for t_ns, raw in self.inbound:
            for fr in decode_frames(raw).frames:
                out.append(M.Envelope(fr.msg, fr.src_system, fr.src_component, t_ns, fr.raw))
        return out


def _records(f):
    from mcap.stream_reader import StreamReader

    return StreamReader(f, record_size_limit=1 << 30).records


def read_recording(path) -> Recording:
    """Read a companion MCAP (complete or truncated); RecordingError for anything else."""
    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata

    path = str(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise RecordingError(f"cannot open {path}: {e}") from e
    rec = Recording(path, {}, None, [], [], [], {}, {})
    channels: dict[int, str] = {}
    header = None
    with f:
        it = _records(f)
        try:
            for r in it:
                if isinstance(r, Header):
                    header = r
                elif isinstance(r, Metadata):
                    if r.name == T.METADATA_NAME:
                        rec.metadata = dict(r.metadata)
                elif isinstance(r, Attachment):
                    if r.name == T.AIRSPACE_ATTACHMENT:
                        rec.airspace = json.loads(r.data)
                elif not rec.metadata and isinstance(r, (Channel, Message, Chunk, Footer)):
                    raise _foreign(path, header)
                elif isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message):
                    topic = channels.get(r.channel_id, "")
                    rec.topics[topic] = rec.topics.get(topic, 0) + 1
                    if topic == T.RAW_IN.name:
                        rec.inbound.append((r.log_time, r.data))
                    elif topic == T.RAW_OUT.name:
                        rec.outbound.append((r.log_time, r.data))
                    elif topic == T.TICK_T.name:
                        d = json.loads(r.data)
                        rec.ticks.append((int(d["t_ns"]), int(d["received"])))
                    else:
                        rec.json.setdefault(topic, []).append((r.log_time, json.loads(r.data)))
        except InvalidMagic as e:
            raise RecordingError(f"{path} is not an MCAP file ({e}); a tlog must be converted first: "
                                 "companion convert FLIGHT.tlog -o FLIGHT.mcap") from e
        except RecordingError:
            raise
        except (EndOfFile, McapError, struct.error, ValueError, KeyError, RuntimeError, OSError) as e:
            if header is None:
                raise RecordingError(f"{path} is not a readable MCAP file: {type(e).__name__}: {e}") from e
            rec.truncated = True
            rec.problem = f"the file ends inside a record ({type(e).__name__}); read up to the last complete chunk"
    if header is None:
        raise RecordingError(f"{path} is empty: no MCAP header")
    if not rec.metadata:
        raise _foreign(path, header)
    if rec.metadata.get("format") != T.FORMAT:
        raise RecordingError(f"{path} is a companion recording of format {rec.metadata.get('format')!r}; "
                             f"this version reads {T.FORMAT!r}")
    return rec


def _foreign(path: str, header) -> RecordingError:
    what = f"profile {header.profile!r}, written by {header.library!r}" if header is not None else "no header"
    hint = " (a ROS 2 bag: open it in Foxglove or ros2 bag)" if header is not None and header.profile == "ros2" else ""
    return RecordingError(f"{path} is an MCAP file ({what}){hint} but not a companion recording: it has no "
                          f"{T.METADATA_NAME!r} metadata record of format {T.FORMAT}; only files written by the "
                          "companion recorder or `companion convert` can be replayed")
