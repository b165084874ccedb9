"""A live view of a flight in Foxglove: the recorder's channels over the Foxglove WebSocket protocol.

:class:`LiveView` is a :class:`~companion.recorder.TopicPublisher`, the same one
that writes the MCAP file, so the live channels are the file's (topics and
schemas of :mod:`companion.topics`; the raw MAVLink channels are left out: a
viewer cannot decode them). It serves them with the ``foxglove-sdk`` package
(``pip install 'cpg-companion[live]'``): open Foxglove, *Open connection*,
``ws://127.0.0.1:8765``.

It never disturbs the loop: messages are encoded in the loop (as for the file)
and put on a bounded queue (``queue_size``); when it is full the oldest is
dropped and counted (:attr:`LiveView.dropped`). A thread hands them to the
server, which keeps its own per-client backlog and drops for a slow client.
A client connecting or leaving changes nothing the companion does.
"""

from __future__ import annotations

import collections
import logging
import threading
import time

from companion import topics as T
from companion.errors import CompanionError
from companion.recorder import TopicPublisher

log = logging.getLogger("companion.live")

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
QUEUE_SIZE = 4096  # messages waiting for the publisher thread
CLIENT_BACKLOG = 1024  # messages the server keeps per client before dropping
LIVE_TOPICS = tuple(t for t in T.ALL_TOPICS if t.message_encoding == T.JSON)


def parse_address(text: str | None) -> tuple[str, int]:
    """``[HOST:]PORT`` (or None: the default, loopback only) → (host, port)."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise CompanionError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= p <= 65535:
        raise CompanionError(f"--live {text!r}: the port must be 0..65535")
    return (host or DEFAULT_HOST) if sep else DEFAULT_HOST, p


INSTALL = ("the live view (--live) needs the [live] extra (foxglove-sdk), which is not installed: "
           "pip install 'cpg-companion[live]' (in a checkout: pip install -e '.[live]'), or run without --live")


def _sdk():
    """The foxglove module; CompanionError saying how to install it when it cannot be imported."""
    try:
        import foxglove
    except ImportError:
        raise CompanionError(INSTALL) from None
    return foxglove


def check_live(address: str | None) -> None:
    """Fail at once when ``--live [[HOST:]PORT]`` (None: not asked) cannot be served: a bad address,
    or no foxglove-sdk. Commands call it before they build a graph or open a link."""
    if address is None:
        return
    parse_address(address)
    _sdk()


class LiveView(TopicPublisher):
    """Serve a run live. ``address``: (host, port); port 0 picks a free one (see :attr:`port`)."""

    def __init__(self, address: tuple[str, int] = (DEFAULT_HOST, DEFAULT_PORT), *, airspace=None, settings=None,
                 altitude_m: float | None = None, queue_size: int = QUEUE_SIZE, name: str = "cpg-companion") -> None:
        super().__init__(airspace, settings, altitude_m)
        fg = _sdk()
        self._ctx = fg.Context()
        self._channels = {t.name: fg.Channel(t.name, schema=fg.Schema(name=t.schema_name, encoding=T.JSONSCHEMA,
                                                                     data=t.schema_bytes()),
                                             message_encoding=T.JSON, context=self._ctx)
                          for t in LIVE_TOPICS}
        host, port = address
        try:
            self._server = fg.start_server(name=name, host=host, port=port, context=self._ctx,
                                           message_backlog_size=CLIENT_BACKLOG)
        except Exception as e:  # noqa: BLE001 - the SDK's own error types
            raise CompanionError(f"cannot serve the live view on {host}:{port}: {e}; choose another port "
                                 "with --live PORT") from None
        self.host = host
        self._queue: collections.deque = collections.deque()
        self._size = queue_size
        self._cv = threading.Condition()
        self._stop = False
        self.dropped = 0  # messages dropped because the queue was full
        self.published = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="companion-live", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return self._server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # -- TopicPublisher -------------------------------------------------------------------
    def _put(self, topic: T.Topic, t_ns: int, data: bytes) -> None:
        if topic.name not in self._channels:
            return  # raw MAVLink: file only
        with self._cv:
            if len(self._queue) >= self._size:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append((topic.name, int(t_ns), data))
            self._cv.notify()

    def _guard(self, fn, *args) -> None:
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - never into the control loop
            self.errors += 1
            if self.errors == 1:
                log.warning("live view: %s (further errors counted, not logged)", e)

    # -- the publisher thread ---------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._stop:
                    self._cv.wait(0.5)
                if not self._queue and self._stop:
                    return
                batch = list(self._queue)
                self._queue.clear()
            for name, t_ns, data in batch:
                try:
                    self._channels[name].log(data, log_time=max(0, t_ns))
                    self.published += 1
                except Exception as e:  # noqa: BLE001
                    self.errors += 1
                    if self.errors == 1:
                        log.warning("live view: %s", e)

    def drain(self, timeout_s: float = 5.0) -> None:
        """Wait until everything queued was handed to the server."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._cv:
                if not self._queue:
                    return
            time.sleep(0.01)

    def close(self) -> None:
        """Stop the thread and the server. Safe to call twice."""
        with self._cv:
            if self._stop:
                return
            self._stop = True
            self._cv.notify()
        self._thread.join(5.0)
        self._server.stop()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_live(address, **kw) -> LiveView:
    """:class:`LiveView` that also publishes the airspace right away."""
    view = LiveView(address, **kw)
    view.record_airspace(0)
    return view


def replay_live(path, view: LiveView, speed: float = 1.0, sleep=time.sleep, clock=time.monotonic) -> int:
    """Play the JSON channels of a companion MCAP into ``view`` at ``speed`` × the recorded pace;
    the number of messages played."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    if speed <= 0:
        raise CompanionError(f"--speed must be > 0, got {speed}")
    n, t0_rec, t0_wall = 0, None, clock()
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(topics=list(view._channels),
                                                                         log_time_order=False):
                if t0_rec is None:
                    t0_rec = message.log_time
                wait = (message.log_time - t0_rec) * 1e-9 / speed - (clock() - t0_wall)
                if wait > 0:
                    sleep(wait)
                view._put(T.BY_NAME[channel.topic], message.log_time, bytes(message.data))
                n += 1
        except (McapError, ValueError):  # a truncated file: play what is there
            pass
    view.drain()
    return n
