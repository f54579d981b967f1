"""The cell's Zenoh bus: sessions from standard flags, typed publish and subscribe, queries, liveliness.

Consumes and produces ``proto`` messages. Sensor streams are latest-only (a slow reader sees the newest
sample per key); commands and events are FIFO (every sample, in order). A payload that does not decode,
or carries another schema, is counted, logged at most once a second, and dropped.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import zenoh
import zenoh.ext as zenoh_ext

import proto
from proto import topics
from proto.base import DecodeError, Message, decode, decode_any, encode, schema_of
from proto.topics import Qos, Stream

log = logging.getLogger("hrcell.bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


def free_loopback_endpoint() -> str:
    """A TCP endpoint on loopback whose port is free now (the OS's pick), for a session of its own."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
FIFO_DEPTH = 4096
_PUT = zenoh.SampleKind.PUT


class BusError(RuntimeError):
    """A request that got an error reply, or no reply."""


class BusTimeout(BusError):
    """A request that got no reply in time."""


# --------------------------------------------------------------------------------------------------
# Session configuration


@dataclass
class BusOptions:
    """What a Zenoh session needs: the standard flags of the zenoh examples, and scouting.

    Multicast scouting is off unless asked for: cells find each other through explicit endpoints.
    """

    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config: str | None = None
    cfg: list[str] = field(default_factory=list)
    multicast_scouting: bool = False

    def to_zenoh(self) -> zenoh.Config:
        conf = zenoh.Config.from_file(self.config) if self.config else zenoh.Config()
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode {self.mode!r} must be peer, client or router")
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        for item in self.cfg:
            path, sep, value = item.partition(":")
            if not sep or not path:
                raise ValueError(f"--cfg {item!r} must be KEY:JSON5VALUE")
            conf.insert_json5(path, value)
        return conf

    def with_default_connect(self) -> BusOptions:
        """These options, connecting to the local cell's default endpoint when no endpoint is given.

        A peer listens on loopback only unless told otherwise: Zenoh's default would be every interface.
        """
        if self.config:
            return self
        return BusOptions(
            mode=self.mode,
            connect=list(self.connect) or ([] if self.listen else [DEFAULT_ENDPOINT]),
            listen=list(self.listen) or ([LOOPBACK_ANY_PORT] if self.mode == "peer" else []),
            cfg=list(self.cfg),
            multicast_scouting=self.multicast_scouting,
        )


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The standard Zenoh flags: ``--mode --connect --listen --config --cfg``, and ``--multicast``."""
    g = parser.add_argument_group("bus (Zenoh)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=None)
    g.add_argument("--connect", "-e", action="append", default=[], metavar="ENDPOINT")
    g.add_argument("--listen", "-l", action="append", default=[], metavar="ENDPOINT")
    g.add_argument("--config", "-c", default=None, metavar="FILE", help="a Zenoh JSON5 config file")
    g.add_argument("--cfg", action="append", default=[], metavar="KEY:JSON5", help="a Zenoh config entry")
    g.add_argument("--multicast", action="store_true", help="enable multicast scouting (off by default)")


def options_from_args(args: argparse.Namespace, base: BusOptions | None = None) -> BusOptions:
    """Bus options from parsed flags; flags given override ``base`` (a deploy file's bus section)."""
    base = base or BusOptions()
    return BusOptions(
        mode=args.mode or base.mode,
        connect=args.connect or list(base.connect),
        listen=args.listen or list(base.listen),
        config=args.config or base.config,
        cfg=list(base.cfg) + list(args.cfg),
        multicast_scouting=args.multicast or base.multicast_scouting,
    )


# --------------------------------------------------------------------------------------------------
# Counters


class _OncePerSecond:
    """Logs a warning at most once a second, with the count of what it held back."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0):
        self._logger = logger
        self._period_s = period_s
        self._last = 0.0
        self._held = 0
        self._lock = threading.Lock()

    def warning(self, fmt: str, *args: object) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._last < self._period_s:
                self._held += 1
                return
            held, self._held, self._last = self._held, 0, now
        suffix = f" (and {held} more since the last report)" if held else ""
        self._logger.warning(fmt + suffix, *args)


class BusStats:
    """Counts of what a bus moved and what it rejected.

    Publishers and subscribers count their own traffic (no lock on the hot path); the totals here add
    them up when read. Rejections are rare and counted under a lock, exactly.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._publishers: list[Publisher] = []
        self._subscribers: list[Subscriber] = []
        self.queries_in = 0
        self.replies_out = 0
        self.rejected = 0
        self.rejected_by_key: collections.Counter[str] = collections.Counter()
        self._log = _OncePerSecond(log)

    def track(self, entity: Publisher | Subscriber) -> None:
        with self._lock:
            (self._publishers if isinstance(entity, Publisher) else self._subscribers).append(entity)

    @property
    def messages_in(self) -> int:
        """Samples and queries that arrived, valid or not."""
        return sum(s.arrived for s in self._subscribers) + self.queries_in

    @property
    def messages_out(self) -> int:
        return sum(p.sent for p in self._publishers) + self.replies_out

    def reject(self, key: str, reason: str) -> None:
        with self._lock:
            self.rejected += 1
            self.rejected_by_key[key] += 1
            total = self.rejected
        self._log.warning("dropped a message on %s: %s [%d rejected in all]", key, reason, total)

    def snapshot_out(self) -> dict[str, int]:
        """Messages published so far, by key."""
        out: collections.Counter[str] = collections.Counter()
        for p in list(self._publishers):
            out[p.key] += p.sent
        return dict(out)


# --------------------------------------------------------------------------------------------------
# Publishing


class Publisher(Generic[M]):
    """Publishes one stream's messages.

    ``publish`` stamps the message's header in place: cell, source (this service), sequence number and
    publish time, and the capture time when it is still 0. To pass a received message on, build a new
    one: re-publishing an object keeps its first capture time and takes this service as its source.
    Thread-safe, and safe while the bus closes: once undeclared, a publish sends nothing (a callback
    still running as its service stops).
    """

    def __init__(self, bus: Bus, key: str, stream: Stream):
        self.key = key
        self.stream = stream
        self.sent = 0
        self._bus = bus
        self._seq = 0
        self._lock = threading.Lock()
        self._undeclared = False
        sensor = stream.qos is Qos.SENSOR
        settings = dict(
            encoding=zenoh.Encoding("application/msgpack").with_schema(schema_of(stream.type)),
            congestion_control=zenoh.CongestionControl.DROP if sensor else zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA if sensor else zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
            reliability=zenoh.Reliability.RELIABLE,
        )
        if stream.latched:  # the newest sample stays in a cache that late subscribers' history queries read
            self._pub = zenoh_ext.declare_advanced_publisher(
                bus.session, key, cache=zenoh_ext.CacheConfig(max_samples=1), publisher_detection=True, **settings
            )
        else:
            self._pub = bus.session.declare_publisher(key, **settings)

    def publish(self, msg: M) -> None:
        if type(msg) is not self.stream.type and not isinstance(msg, self.stream.type):
            raise TypeError(f"{self.key} carries {self.stream.type.__name__}, not {type(msg).__name__}")
        header = msg.header  # every top-level message has one (checked by the contract tests)
        with self._lock:
            if self._undeclared:
                return
            self._seq += 1
            now = time.time_ns()
            header.cell_id = self._bus.cell
            header.source = self._bus.service
            header.seq = self._seq
            header.publish_time_ns = now
            if not header.capture_time_ns:
                header.capture_time_ns = now
            self._pub.put(encode(msg))
            self.sent += 1

    def undeclare(self) -> None:
        with self._lock:
            if not self._undeclared:
                self._undeclared = True
                self._pub.undeclare()


# --------------------------------------------------------------------------------------------------
# Subscribing


class Subscriber(Generic[M]):
    """Typed messages from a key expression.

    Every sample is decoded on arrival; what fails to decode is counted and dropped, so the newest
    *valid* sample is what a reader gets. With ``qos`` SENSOR it holds only the newest undelivered message
    per key; with COMMAND it holds them all in order (up to ``FIFO_DEPTH``, past which the oldest are
    counted as rejected). With ``callback`` each message is handed over instead of held. With ``history``
    it also receives, when it starts and whenever a publisher appears, the newest message that each
    latched publisher on ``key_expr`` keeps (``Stream.latched``): a late joiner sees the fixed scene.
    """

    def __init__(
        self,
        bus: Bus,
        key_expr: str,
        type_: type[M] | None,
        qos: Qos,
        callback: Callable[[str, M], None] | None = None,
        history: bool = False,
    ):
        self.key_expr = key_expr
        self.type = type_
        self.qos = qos
        self._bus = bus
        self._callback = callback
        self._cond = threading.Condition()
        self._latest: dict[str, M] = {}
        self._fifo: collections.deque[tuple[str, M]] = collections.deque()
        self._closed = False
        self.arrived = 0  # samples, valid or not
        self.received = 0  # valid messages handed to the reader or the callback
        # A key without wildcards names every sample's key: no need to read it off each sample.
        self._fixed_key = key_expr if "*" not in key_expr else None
        bus.stats.track(self)
        if history:
            self._sub = zenoh_ext.declare_advanced_subscriber(
                bus.session, key_expr, self._on_sample, history=zenoh_ext.HistoryConfig(detect_late_publishers=True)
            )
        else:
            self._sub = bus.session.declare_subscriber(key_expr, self._on_sample)

    def _decode(self, key: str, payload: bytes) -> M | None:
        try:
            msg = decode(payload, self.type) if self.type is not None else decode_any(payload)
        except DecodeError as exc:
            self._bus.stats.reject(key, exc.reason)
            return None
        return msg  # type: ignore[return-value]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != _PUT:
            return
        key = self._fixed_key or str(sample.key_expr)
        self.arrived += 1
        msg = self._decode(key, sample.payload.to_bytes())
        if msg is None:
            return
        if self._callback is not None:
            self.received += 1
            try:
                self._callback(key, msg)
            except Exception:
                log.exception("callback for %s failed", key)
            return
        with self._cond:
            if self.qos is Qos.SENSOR:
                self._latest.pop(key, None)  # re-insert: the dict's order is the order of arrival
                self._latest[key] = msg
            else:
                if len(self._fifo) >= FIFO_DEPTH:
                    dropped_key, _ = self._fifo.popleft()
                    self._bus.stats.reject(dropped_key, f"FIFO full ({FIFO_DEPTH}), oldest dropped")
                self._fifo.append((key, msg))
            self._cond.notify()

    def _pop(self) -> tuple[str, M] | None:
        if self.qos is Qos.SENSOR:
            if not self._latest:
                return None
            k = next(iter(self._latest))
            return k, self._latest.pop(k)
        return self._fifo.popleft() if self._fifo else None

    def recv_with_key(self, timeout_s: float | None = None) -> tuple[str, M] | None:
        """The next valid message and its key; None if ``timeout_s`` passes or the bus closes."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._cond:
            item = self._pop()
            while item is None:
                if self._closed:
                    return None
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None
                self._cond.wait(remaining)
                item = self._pop()
            self.received += 1
            return item

    def recv(self, timeout_s: float | None = None) -> M | None:
        """The next valid message; None if ``timeout_s`` passes or the bus closes."""
        got = self.recv_with_key(timeout_s)
        return None if got is None else got[1]

    def try_recv(self) -> M | None:
        return self.recv(timeout_s=0.0)

    def __iter__(self) -> Iterator[M]:
        while (msg := self.recv()) is not None:
            yield msg

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


# --------------------------------------------------------------------------------------------------
# The bus


class Bus:
    """A Zenoh session speaking ``proto`` messages for one service of one cell."""

    def __init__(self, options: BusOptions | zenoh.Config, *, cell: str, service: str):
        self.cell = topics.check_name(cell, "cell")
        self.service = topics.check_name(service, "service")
        if service == topics.ALIVE:
            raise ValueError(f"{topics.ALIVE!r} is not a service name: its keys hold liveliness tokens")
        self.stats = BusStats()
        conf = options.to_zenoh() if isinstance(options, BusOptions) else options
        conf.insert_json5("timestamping/enabled", "true")  # latched publishers order their cache by time
        self.session = zenoh.open(conf)
        self._subscribers: list[Subscriber] = []
        self._declared: list = []
        self._lock = threading.Lock()
        self._closed = False

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # keys
    def key(self, stream: Stream, instance: str | None = None, service: str | None = None) -> str:
        return topics.key(self.cell, service or self.service, stream, instance)

    # publish
    def publisher(self, stream: Stream, instance: str | None = None) -> Publisher:
        if stream.instanced and instance is None:
            raise ValueError(f"stream {stream.name!r} needs an instance name")
        if not stream.instanced and instance is not None:
            raise ValueError(f"stream {stream.name!r} takes no instance name")
        pub = Publisher(self, self.key(stream, instance), stream)
        self.stats.track(pub)
        with self._lock:
            self._declared.append(pub)
        return pub

    # subscribe
    def subscribe(
        self,
        key_expr: str,
        type_: type[M] | None = None,
        *,
        qos: Qos = Qos.COMMAND,
        callback: Callable[[str, M], None] | None = None,
        history: bool = False,
    ) -> Subscriber[M]:
        """Messages of ``type_`` (None: any registered type) on ``key_expr``; ``history``: see ``Subscriber``."""
        sub: Subscriber[M] = Subscriber(self, key_expr, type_, qos, callback, history)
        with self._lock:
            self._subscribers.append(sub)
        return sub

    def subscribe_stream(
        self,
        stream: Stream,
        service: str | None = None,
        instance: str | None = None,
        callback: Callable[[str, Message], None] | None = None,
    ) -> Subscriber:
        """A stream of one service (None: any), one instance or (None) all of them, with its QoS."""
        if instance is None:
            key_expr = topics.stream_pattern(self.cell, service, stream)
        else:
            key_expr = topics.key(self.cell, service or "*", stream, instance) if service else (
                f"{topics.ROOT}/{self.cell}/*/{stream.name}/{topics.check_name(instance, 'instance')}"
            )
        return self.subscribe(key_expr, stream.type, qos=stream.qos, callback=callback, history=stream.latched)

    # queries
    def serve(
        self,
        key_expr: str,
        request_type: type[M],
        handler: Callable[[M], Message],
    ) -> None:
        """Answer queries on ``key_expr``: decode the request, reply with what ``handler`` returns.

        A request that does not decode, or a handler that raises, gets an error reply with the reason.
        """

        def on_query(query: zenoh.Query) -> None:
            # The query is answered when it is dropped: the with-block ends it even if a log record
            # (which keeps the traceback and so the query) outlives this call.
            with query:
                answer(query)

        def answer(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            if query.payload is None:
                self.stats.reject(key, "query without a payload")
                query.reply_err(f"expected a {schema_of(request_type)} payload")
                return
            try:
                request = decode(query.payload.to_bytes(), request_type)
            except DecodeError as exc:
                self.stats.reject(key, exc.reason)
                query.reply_err(exc.reason)
                return
            self.stats.queries_in += 1
            try:
                reply = handler(request)
            except Exception as exc:
                log.exception("query handler on %s failed", key)
                query.reply_err(f"{type(exc).__name__}: {exc}")
                return
            query.reply(key, encode(reply))
            self.stats.replies_out += 1

        q = self.session.declare_queryable(key_expr, on_query)
        with self._lock:
            self._declared.append(q)

    def request(
        self,
        key_expr: str,
        request: Message,
        reply_type: type[R],
        timeout_s: float = 2.0,
    ) -> R:
        """Send a query and return the first valid reply; raise BusTimeout or BusError otherwise."""
        replies = self.session.get(key_expr, payload=encode(request), timeout=timeout_s)
        errors = []
        for reply in replies:
            if reply.ok is not None:
                try:
                    return decode(reply.ok.payload.to_bytes(), reply_type)
                except DecodeError as exc:
                    self.stats.reject(key_expr, exc.reason)
                    errors.append(exc.reason)
            else:
                text = reply.err.payload.to_bytes().decode(errors="replace")
                # zenoh's own error reply says time ran out (its replier id is unset, or seen set as
                # well when the machine is loaded); any other error reply is the queryable's answer.
                if reply.replier_id is not None and text != "Timeout":
                    errors.append(text)
        if errors:
            raise BusError(f"{key_expr}: {'; '.join(errors)}")
        raise BusTimeout(f"{key_expr}: no reply within {timeout_s} s")

    # liveliness
    def declare_token(self, key: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(key)
        with self._lock:
            self._declared.append(token)
        return token

    def alive(self, pattern: str, timeout_s: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens alive now that match ``pattern``."""
        keys = []
        for reply in self.session.liveliness().get(pattern, timeout=timeout_s):
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))
        return sorted(set(keys))

    def watch_alive(self, pattern: str, on_change: Callable[[str, bool], None]) -> None:
        """Call ``on_change(key, alive)`` for each token that appears (also those present now) or goes."""

        def on_sample(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        sub = self.session.liveliness().declare_subscriber(pattern, on_sample, history=True)
        with self._lock:
            self._declared.append(sub)

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs, declared = list(self._subscribers), list(self._declared)
        for sub in subs:
            sub.close()
        for entity in reversed(declared):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        self.session.close()


def info(bus: Bus) -> dict[str, object]:
    """This session's Zenoh identity and its neighbours."""
    i = bus.session.info
    return {
        "zid": str(i.zid()),
        "routers": [str(z) for z in i.routers_zid()],
        "peers": [str(z) for z in i.peers_zid()],
        "links": [str(link) for link in i.links()],
    }


__all__ = [
    "DEFAULT_ENDPOINT",
    "Bus",
    "BusError",
    "BusOptions",
    "BusStats",
    "BusTimeout",
    "Publisher",
    "Subscriber",
    "add_bus_arguments",
    "info",
    "options_from_args",
    "proto",
]
