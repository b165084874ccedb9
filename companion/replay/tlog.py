"""``companion convert``: the frames of a MAVLink tlog written into a companion MCAP.

Every frame passes through on ``/mavlink/in`` at its tlog receive time (integer ns); the key
messages also get their JSON / Foxglove channels (:mod:`companion.recorder`).
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.link.framing import decode_frames, read_tlog
from companion.errors import RecordingError


def convert(tlog, out_mcap, *, airspace=None) -> "ConvertResult":
    """Write the frames of a tlog into a companion MCAP (every frame passes through on ``/mavlink/in``).

    Key messages also get their JSON / Foxglove channels. ``airspace``
    (optional) adds the zones and enables GeoJSON of replanned paths later.
    """
    from companion.recorder import McapRecorder

    rec = McapRecorder(out_mcap, airspace=airspace, source="tlog")
    if airspace is not None:
        rec.record_airspace(0)
    n = 0
    first = last = None
    try:
        records = read_tlog(tlog)
        for t_ns, raw in records:
            for fr in decode_frames(raw).frames:
                rec.record_frame(t_ns, fr.raw, fr.msg, fr.src_system, fr.src_component)
            n += 1
            first = t_ns if first is None else first
            last = t_ns
    except OSError as e:
        rec.close()
        raise RecordingError(f"cannot read {tlog}: {e}") from e
    status = rec.close()
    return ConvertResult(str(tlog), str(out_mcap), n, first, last, status)


@dataclass(frozen=True, slots=True)
class ConvertResult:
    tlog: str
    mcap: str
    frames: int
    first_t_ns: int | None
    last_t_ns: int | None
    status: object  # RecorderStatus

    def __bool__(self) -> bool:
        return bool(self.status)
