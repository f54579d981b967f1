"""common.bus over real Zenoh on loopback: pub/sub semantics, rejects, queries, liveliness, lifecycle."""

from __future__ import annotations

import logging
import threading
import time
import uuid

import msgpack
import pytest
import zenoh

import proto
from common.bus import FIFO_DEPTH, Bus, BusError, BusOptions, BusTimeout
from proto import topics
from tests.conftest import endpoint

pytestmark = pytest.mark.timeout(60)

TEST_CELL = "testcell"  # the cell of the bus_pair fixture


def _settle(pub_bus: Bus, sub_bus: Bus, timeout_s: float = 5.0) -> None:
    """Return once ``pub_bus`` routes to every subscriber ``sub_bus`` declared before this call.

    Declarations travel in order over the link, so once a probe subscriber declared last gets a sample,
    the subscribers declared before it are known to the publishing side too.
    """
    got = threading.Event()
    probe = f"probe/{uuid.uuid4().hex}"  # outside hrc/**: no subscriber of the cell sees it
    zsub = sub_bus.session.declare_subscriber(probe, lambda sample: got.set())
    try:
        deadline = time.monotonic() + timeout_s
        while not got.is_set():
            assert time.monotonic() < deadline, "subscriber declaration never reached the publisher"
            pub_bus.session.put(probe, b"probe")
            got.wait(0.01)
    finally:
        zsub.undeclare()


def _health(**kw) -> proto.Health:
    state = proto.LifecycleState.ACTIVE
    return proto.Health(header=proto.Header(**kw), service="alpha", module="tests", state=state)


def _command(i: int, arm: str = "left") -> proto.JointCommand:
    return proto.JointCommand(header=proto.Header(), arm=arm, names=["j1"], position_rad=[float(i)])


def _joint_state(i: int, arm: str) -> proto.JointState:
    return proto.JointState(header=proto.Header(), arm=arm, names=["j1"], position_rad=[float(i)])


def _bad_payloads() -> dict[str, bytes]:
    good = proto.encode(_command(0))
    return {
        "garbage": b"\xc1\xffnot msgpack at all",
        "empty": b"",
        "truncated": good[: len(good) // 2],
        "wrong schema": proto.encode(proto.Clock(header=proto.Header(), sim_time_ns=1, step=1)),
        "wrong field type": msgpack.packb({**msgpack.unpackb(good), "arm": 42}),
    }


# --------------------------------------------------------------------------------------------------
# Publish and subscribe


def test_typed_round_trip_fills_the_header(bus_pair):
    a, b = bus_pair
    sub = b.subscribe_stream(topics.HEALTH, service="alpha")
    pub = a.publisher(topics.HEALTH)
    _settle(a, b)

    sent = [_health(), _health(capture_time_ns=123_456_789), _health(frame_id="base")]
    got = []
    for msg in sent:  # one at a time: health is a sensor stream, latest only
        t0 = time.time_ns()
        pub.publish(msg)
        t1 = time.time_ns()
        got.append(sub.recv_with_key(timeout_s=5.0))
        assert got[-1] is not None
        assert t0 <= got[-1][1].header.publish_time_ns <= t1
    assert [k for k, _ in got] == ["hrc/testcell/alpha/health"] * 3
    msgs = [m for _, m in got]
    assert [m.header.seq for m in msgs] == [1, 2, 3]
    for m, original in zip(msgs, sent, strict=True):
        assert type(m) is proto.Health
        assert m == original, "the publisher fills in the header of the message it was given"
        assert m.header.cell_id == TEST_CELL and m.header.source == "alpha"
    assert msgs[0].header.capture_time_ns == msgs[0].header.publish_time_ns, "capture time defaults to now"
    assert msgs[1].header.capture_time_ns == 123_456_789, "a given capture time is kept"
    assert msgs[2].header.frame_id == "base"
    assert sub.try_recv() is None
    assert a.stats.messages_out == 3 and a.stats.snapshot_out() == {pub.key: 3}
    assert b.stats.messages_in == 3 and b.stats.rejected == 0 and sub.received == 3


def test_publisher_checks_type_and_instance(bus_pair):
    a, _ = bus_pair
    pub = a.publisher(topics.HEALTH)
    with pytest.raises(TypeError):
        pub.publish(proto.Clock(header=proto.Header(), sim_time_ns=0, step=0))
    with pytest.raises(ValueError):
        a.publisher(topics.JOINT_STATE)  # instanced: needs an instance
    with pytest.raises(ValueError):
        a.publisher(topics.HEALTH, "extra")  # not instanced
    with pytest.raises(ValueError):
        a.publisher(topics.JOINT_STATE, "Left")
    assert a.publisher(topics.JOINT_STATE, "left").key == "hrc/testcell/alpha/joint_state/left"
    assert a.stats.messages_out == 0


def test_subscribe_stream_filters_by_service_and_instance(bus_pair):
    a, b = bus_pair
    from_alpha = b.subscribe_stream(topics.HEALTH, service="alpha")
    cam1 = b.subscribe_stream(topics.RGB, instance="cam1")
    _settle(a, b)
    b.publisher(topics.HEALTH).publish(_health())  # beta's own health: not alpha's
    a.publisher(topics.HEALTH).publish(_health())
    img = proto.Image(header=proto.Header(), camera_id="x", width_px=1, height_px=1, data=b"\x01\x02\x03")
    a.publisher(topics.RGB, "cam0").publish(img)
    a.publisher(topics.RGB, "cam1").publish(img)

    got = from_alpha.recv_with_key(timeout_s=5.0)
    assert got is not None and got[0] == "hrc/testcell/alpha/health" and got[1].header.source == "alpha"
    got = cam1.recv_with_key(timeout_s=5.0)
    assert got is not None and got[0] == "hrc/testcell/alpha/rgb/cam1"
    time.sleep(0.2)
    assert from_alpha.try_recv() is None
    assert cam1.try_recv() is None


def test_sensor_stream_keeps_only_the_newest_per_key(bus_pair, wait_until):
    a, b = bus_pair
    sub = b.subscribe_stream(topics.JOINT_STATE)
    assert sub.qos is topics.Qos.SENSOR
    left, right = a.publisher(topics.JOINT_STATE, "left"), a.publisher(topics.JOINT_STATE, "right")
    _settle(a, b)
    for i in range(5):
        left.publish(_joint_state(i, "left"))
        right.publish(_joint_state(10 + i, "right"))
    assert wait_until(lambda: b.stats.messages_in == 10), f"only {b.stats.messages_in} of 10 arrived"

    first, second = sub.recv_with_key(timeout_s=1.0), sub.recv_with_key(timeout_s=1.0)
    assert first is not None and second is not None
    assert (first[0], first[1].position_rad, first[1].header.seq) == (left.key, [4.0], 5)
    assert (second[0], second[1].position_rad, second[1].header.seq) == (right.key, [14.0], 5)
    assert sub.try_recv() is None, "older samples of a sensor stream must be gone"
    assert b.stats.rejected == 0

    right.publish(_joint_state(99, "right"))
    got = sub.recv_with_key(timeout_s=5.0)
    assert got is not None and got[0] == right.key and got[1].position_rad == [99.0]


def test_a_latched_stream_hands_its_newest_message_to_a_subscriber_that_joins_later(make_bus, free_port, wait_until):
    ep = endpoint(free_port())
    twin = make_bus("twin", listen=[ep])
    scene = twin.publisher(topics.SCENE, "static")
    info = twin.publisher(topics.JOINT_STATE, "left")  # not latched: gone once published
    for i in range(3):
        scene.publish(proto.SceneState(header=proto.Header(frame_id=f"v{i}")))
        info.publish(_joint_state(i, "left"))
    late = make_bus("late", connect=[ep])
    got: list[tuple[str, str]] = []
    late.subscribe(topics.cell_pattern(TEST_CELL), None, callback=lambda k, m: got.append((k, m.header.frame_id)), history=True)
    plain = late.subscribe_stream(topics.JOINT_STATE)
    assert wait_until(lambda: got, 10.0), "the latched scene never reached the late subscriber"
    assert got == [(scene.key, "v2")], "only the newest latched message, and nothing unlatched"
    assert plain.try_recv() is None
    scene.publish(proto.SceneState(header=proto.Header(frame_id="v3")))
    assert wait_until(lambda: len(got) == 2, 5.0) and got[1] == (scene.key, "v3"), got


def test_command_stream_delivers_every_message_in_order(bus_pair, wait_until):
    a, b = bus_pair
    sub = b.subscribe_stream(topics.JOINT_COMMAND, instance="left")
    assert sub.qos is topics.Qos.COMMAND
    pub = a.publisher(topics.JOINT_COMMAND, "left")
    _settle(a, b)
    n = 300
    for i in range(n):
        pub.publish(_command(i))
    assert wait_until(lambda: b.stats.messages_in == n), f"only {b.stats.messages_in} of {n} arrived"
    got = [sub.recv(timeout_s=1.0) for _ in range(n)]
    assert [m.position_rad[0] for m in got] == [float(i) for i in range(n)]
    assert [m.header.seq for m in got] == list(range(1, n + 1))
    assert sub.try_recv() is None
    assert b.stats.rejected == 0


def test_command_fifo_overflow_drops_the_oldest_and_counts_them(bus_pair, wait_until):
    a, b = bus_pair
    sub = b.subscribe_stream(topics.ESTOP)
    pub = a.publisher(topics.ESTOP)
    _settle(a, b)
    extra = 5
    for _ in range(FIFO_DEPTH + extra):
        pub.publish(proto.EStopEvent(header=proto.Header(), engaged=True))
    assert wait_until(lambda: b.stats.messages_in == FIFO_DEPTH + extra, 20.0)
    assert b.stats.rejected == extra
    first = sub.recv(timeout_s=1.0)
    assert first is not None and first.header.seq == extra + 1


# --------------------------------------------------------------------------------------------------
# Bad payloads


def test_bad_payloads_are_counted_and_skipped_by_a_queue_subscriber(bus_pair):
    a, b = bus_pair
    k = a.key(topics.JOINT_COMMAND, "left")
    sub = b.subscribe(k, proto.JointCommand)
    _settle(a, b)
    bad = _bad_payloads()
    # Everything goes through session.put with the same options, so it arrives in this order.
    a.session.put(k, proto.encode(_command(1)))
    for payload in bad.values():
        a.session.put(k, payload)
    a.session.put(k, proto.encode(_command(2)))

    first, second = sub.recv(timeout_s=5.0), sub.recv(timeout_s=5.0)
    assert first is not None and first.position_rad == [1.0]
    assert second is not None and second.position_rad == [2.0]
    assert b.stats.rejected == len(bad)
    assert b.stats.rejected_by_key[k] == len(bad)
    assert sub.received == 2

    a.session.put(k, proto.encode(_command(3)))
    third = sub.recv(timeout_s=5.0)
    assert third is not None and third.position_rad == [3.0], "the subscriber keeps delivering"


def test_bad_payloads_on_a_sensor_key_are_counted_and_skipped(bus_pair, wait_until):
    a, b = bus_pair
    sub = b.subscribe_stream(topics.JOINT_STATE)
    _settle(a, b)
    bad = _bad_payloads()
    for i, payload in enumerate(bad.values()):
        a.session.put(a.key(topics.JOINT_STATE, f"bad{i}"), payload)
    good_key = a.key(topics.JOINT_STATE, "left")
    a.session.put(good_key, proto.encode(_joint_state(7, "left")))
    assert wait_until(lambda: b.stats.messages_in == len(bad) + 1)

    got = sub.recv_with_key(timeout_s=1.0)
    assert got is not None and got[0] == good_key and got[1].position_rad == [7.0]
    # wrong schema here is a Clock, and "wrong field type" a JointCommand: both wrong for JointState
    assert b.stats.rejected == len(bad)
    assert sub.try_recv() is None


def test_bad_payloads_are_counted_and_skipped_by_a_callback_subscriber(bus_pair, wait_until):
    a, b = bus_pair
    k = a.key(topics.JOINT_COMMAND, "left")
    got: list[tuple[str, proto.JointCommand]] = []
    b.subscribe(k, proto.JointCommand, callback=lambda key, msg: got.append((key, msg)))
    _settle(a, b)
    bad = _bad_payloads()
    a.session.put(k, proto.encode(_command(1)))
    for payload in bad.values():
        a.session.put(k, payload)
    a.session.put(k, proto.encode(_command(2)))

    assert wait_until(lambda: len(got) == 2), got
    assert [(key, m.position_rad) for key, m in got] == [(k, [1.0]), (k, [2.0])]
    assert wait_until(lambda: b.stats.rejected == len(bad)), b.stats.rejected
    a.session.put(k, proto.encode(_command(3)))
    assert wait_until(lambda: len(got) == 3) and got[2][1].position_rad == [3.0]


@pytest.mark.parametrize("mode", ["queue", "callback"])
def test_deeply_nested_payload_is_counted_and_skipped(bus_pair, mode, wait_until):
    """A payload nested past the recursion limit is a bad payload like any other, not a crash."""
    a, b = bus_pair
    k = a.key(topics.JOINT_COMMAND, "left")
    got = []
    if mode == "callback":
        sub = b.subscribe(k, proto.JointCommand, callback=lambda key, msg: got.append(msg))
    else:
        sub = b.subscribe(k, proto.JointCommand)
    _settle(a, b)
    head = msgpack.packb("schema") + msgpack.packb(proto.schema_of(proto.JointCommand))
    # BLOCK, as our command publishers use: a plain session.put may drop a sample behind a large one.
    block = zenoh.CongestionControl.BLOCK
    a.session.put(k, b"\x82" + head + b"\xa5extra" + b"\x91" * 50_000 + b"\xc0", congestion_control=block)
    a.session.put(k, proto.encode(_command(5)), congestion_control=block)
    if mode == "queue":
        msg = sub.recv(timeout_s=5.0)  # must not raise
        assert msg is not None and msg.position_rad == [5.0]
    else:
        assert wait_until(lambda: len(got) == 1) and got[0].position_rad == [5.0]
    assert wait_until(lambda: b.stats.rejected == 1, 1.0), f"rejected = {b.stats.rejected}"


def test_a_raising_callback_does_not_kill_the_subscriber(bus_pair, wait_until, caplog):
    caplog.set_level(logging.ERROR, logger="hrcell.bus")
    a, b = bus_pair
    seen: list[float] = []

    def callback(key, msg):
        seen.append(msg.position_rad[0])
        if len(seen) % 2 == 1:
            raise RuntimeError("callback failure on purpose")

    sub = b.subscribe_stream(topics.JOINT_COMMAND, callback=callback)
    pub = a.publisher(topics.JOINT_COMMAND, "left")
    _settle(a, b)
    for i in range(6):
        pub.publish(_command(i))
    assert wait_until(lambda: len(seen) == 6), seen
    assert seen == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert sub.received == 6
    assert b.stats.rejected == 0
    failures = [r for r in caplog.records if r.name == "hrcell.bus" and pub.key in r.getMessage()]
    assert len(failures) == 3, "each failed callback is logged by the bus, with its key"
    assert all(r.exc_info and r.exc_info[0] is RuntimeError for r in failures)


def test_a_subscriber_of_any_type_decodes_what_the_schema_names(bus_pair, wait_until):
    a, b = bus_pair
    sub = b.subscribe(topics.cell_pattern(TEST_CELL))  # type None: any registered message
    _settle(a, b)
    a.publisher(topics.HEALTH).publish(_health())
    a.publisher(topics.ESTOP).publish(proto.EStopEvent(header=proto.Header(), engaged=False))
    a.session.put(a.key(topics.ESTOP), b"\xc1")
    got = [sub.recv(timeout_s=5.0) for _ in range(2)]
    assert {type(m) for m in got} == {proto.Health, proto.EStopEvent}
    assert wait_until(lambda: sub.try_recv() is None and b.stats.rejected == 1)


# --------------------------------------------------------------------------------------------------
# Queries


def _serve_clock(bus: Bus) -> str:
    k = topics.key(TEST_CELL, bus.service, "step")

    def handler(req: proto.Clock) -> proto.Clock:
        if req.mode == "boom":
            raise ValueError("boom on purpose")
        return proto.Clock(header=proto.Header(), sim_time_ns=req.sim_time_ns + 1_000, step=req.step + 1)

    bus.serve(k, proto.Clock, handler)
    return k


def _clock(step: int = 1, mode: str = "lockstep") -> proto.Clock:
    return proto.Clock(header=proto.Header(), sim_time_ns=5_000, step=step, mode=mode)


def _wait_queryable(client: Bus, k: str, wait_until) -> None:
    def answered() -> bool:
        try:
            client.request(k, _clock(), proto.Clock, timeout_s=0.5)
        except BusTimeout:
            return False
        return True

    assert wait_until(answered, 5.0), f"nobody answers on {k}"


def test_request_reply(bus_pair, wait_until):
    a, b = bus_pair
    k = _serve_clock(a)
    _wait_queryable(b, k, wait_until)
    served = a.stats.messages_in
    reply = b.request(k, _clock(step=41), proto.Clock, timeout_s=2.0)
    assert type(reply) is proto.Clock
    assert (reply.step, reply.sim_time_ns) == (42, 6_000)
    assert a.stats.messages_in == served + 1
    assert a.stats.rejected == 0 and b.stats.rejected == 0


def test_malformed_request_gets_an_error_reply(bus_pair, wait_until):
    a, b = bus_pair
    k = _serve_clock(a)
    _wait_queryable(b, k, wait_until)

    with pytest.raises(BusError) as info:  # a message of another schema
        b.request(k, _health(), proto.Clock, timeout_s=2.0)
    assert not isinstance(info.value, BusTimeout)
    assert "hrc/system/v1/Health" in str(info.value)

    replies = list(b.session.get(k, payload=b"\xc1garbage", timeout=2.0))  # bytes that are no message
    assert len(replies) == 1 and replies[0].ok is None
    assert replies[0].err.payload.to_bytes().decode()

    replies = list(b.session.get(k, timeout=2.0))  # no payload at all
    assert len(replies) == 1 and replies[0].ok is None
    assert "hrc/system/v1/Clock" in replies[0].err.payload.to_bytes().decode()
    assert a.stats.rejected == 3


def test_a_raising_handler_gets_an_error_reply(bus_pair, wait_until):
    a, b = bus_pair
    k = _serve_clock(a)
    _wait_queryable(b, k, wait_until)
    with pytest.raises(BusError, match="ValueError: boom on purpose") as info:
        b.request(k, _clock(mode="boom"), proto.Clock, timeout_s=1.0)
    assert not isinstance(info.value, BusTimeout)
    assert b.request(k, _clock(step=1), proto.Clock).step == 2, "the queryable survives a failed handler"


def test_an_error_reply_is_final_even_when_a_log_handler_keeps_records(bus_pair, wait_until):
    """The serving side logs the handler's exception; a handler that keeps the record (a memory handler,
    an error reporter, pytest's own capture) must not keep the query open until the requester's timeout."""
    a, b = bus_pair
    k = _serve_clock(a)
    _wait_queryable(b, k, wait_until)
    kept: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            kept.append(record)

    handler = Keep()
    bus_log = logging.getLogger("hrcell.bus")
    bus_log.addHandler(handler)
    try:
        t0 = time.monotonic()
        with pytest.raises(BusError) as info:
            b.request(k, _clock(mode="boom"), proto.Clock, timeout_s=3.0)
        elapsed = time.monotonic() - t0
    finally:
        bus_log.removeHandler(handler)
    assert kept, "the failing handler was logged"
    assert str(info.value) == f"{k}: ValueError: boom on purpose"
    assert elapsed < 1.0, f"the error reply took {elapsed:.1f} s: the query stayed open until the timeout"


def test_a_reply_of_the_wrong_type_is_rejected(bus_pair, wait_until):
    a, b = bus_pair
    k = _serve_clock(a)
    _wait_queryable(b, k, wait_until)
    with pytest.raises(BusError, match="hrc/system/v1/Clock"):
        b.request(k, _clock(), proto.Health, timeout_s=2.0)
    assert b.stats.rejected == 1


def test_request_times_out_when_nobody_answers(bus_pair):
    _, b = bus_pair
    t0 = time.monotonic()
    with pytest.raises(BusTimeout):
        b.request(topics.key(TEST_CELL, "nobody", "step"), _clock(), proto.Clock, timeout_s=0.3)
    assert time.monotonic() - t0 < 2.0


def test_request_times_out_when_the_answer_is_late(bus_pair, wait_until):
    a, b = bus_pair
    k = topics.key(TEST_CELL, a.service, "slow")
    release = threading.Event()

    def slow(req: proto.Clock) -> proto.Clock:
        if req.mode == "slow":
            release.wait(3.0)
        return req

    a.serve(k, proto.Clock, slow)
    _wait_queryable(b, k, wait_until)
    t0 = time.monotonic()
    try:
        with pytest.raises(BusTimeout):
            b.request(k, _clock(mode="slow"), proto.Clock, timeout_s=0.3)
        assert 0.25 <= time.monotonic() - t0 < 2.5
    finally:
        release.set()


# --------------------------------------------------------------------------------------------------
# Liveliness


def test_token_visible_through_alive(bus_pair, wait_until):
    a, b = bus_pair
    k = topics.alive_key(TEST_CELL, "beta")
    token = b.declare_token(k)
    pattern = topics.alive_pattern(TEST_CELL)
    assert wait_until(lambda: a.alive(pattern, timeout_s=0.5) == [k]), a.alive(pattern)
    assert a.alive(topics.alive_pattern("othercell"), timeout_s=0.5) == []
    token.undeclare()
    assert wait_until(lambda: a.alive(pattern, timeout_s=0.5) == [])


def test_watch_alive_sees_tokens_appear_and_go_when_their_bus_closes(bus_pair, wait_until):
    a, b = bus_pair
    early, late = topics.alive_key(TEST_CELL, "beta"), topics.alive_key(TEST_CELL, "beta-late")
    b.declare_token(early)
    pattern = topics.alive_pattern(TEST_CELL)
    assert wait_until(lambda: a.alive(pattern, timeout_s=0.5) == [early])

    events: list[tuple[str, bool]] = []
    lock = threading.Lock()

    def on_change(key: str, alive: bool) -> None:
        with lock:
            events.append((key, alive))

    def current() -> dict[str, bool]:
        with lock:
            return dict(events)  # the last event per key

    a.watch_alive(pattern, on_change)
    assert wait_until(lambda: current() == {early: True}), events  # present before the watch: history
    b.declare_token(late)
    assert wait_until(lambda: current() == {early: True, late: True}), events

    b.close()
    assert wait_until(lambda: current() == {early: False, late: False}), events
    assert wait_until(lambda: a.alive(pattern, timeout_s=0.5) == [])
    with lock:
        assert events.count((early, True)) == 1 and events.count((late, True)) == 1


# --------------------------------------------------------------------------------------------------
# Lifecycle and options


def test_close_twice_is_safe_and_wakes_readers(bus_pair):
    _, b = bus_pair
    sub = b.subscribe_stream(topics.JOINT_COMMAND)
    result: list[object] = []
    reader = threading.Thread(target=lambda: result.append(sub.recv()), daemon=True)
    reader.start()
    time.sleep(0.1)
    b.close()
    reader.join(5.0)
    assert not reader.is_alive() and result == [None], "close() must wake a reader blocked in recv()"
    b.close()
    assert b.session.is_closed()
    t0 = time.monotonic()
    assert sub.recv(timeout_s=5.0) is None
    assert time.monotonic() - t0 < 1.0


def test_a_bus_closes_while_another_thread_publishes(make_bus):
    """A service's callback may still publish as the service stops: the close undeclares the publisher
    under it and the publish sends nothing, never an error in either thread (before, zenoh's publisher
    was used from both at once: "Already borrowed")."""
    for k in range(10):
        bus = make_bus(f"closing{k}")
        pub = bus.publisher(topics.JOINT_STATE, "left")
        errors: list[BaseException] = []
        started = threading.Event()

        def publish_on():
            try:
                i = 0
                while True:
                    pub.publish(_joint_state(i, "left"))
                    i += 1
                    started.set()
                    if bus.session.is_closed() and i % 50 == 0:
                        return
            except BaseException as exc:  # noqa: BLE001 - whatever it is, the test reports it
                errors.append(exc)

        thread = threading.Thread(target=publish_on, daemon=True)
        thread.start()
        assert started.wait(5.0)
        bus.close()
        thread.join(5.0)
        assert not thread.is_alive() and errors == []
        sent = pub.sent
        pub.publish(_joint_state(0, "left"))
        assert pub.sent == sent, "an undeclared publisher sends nothing"


def test_bus_is_a_context_manager(make_bus):
    with make_bus("ctx") as bus:
        assert not bus.session.is_closed()
    assert bus.session.is_closed()


@pytest.mark.parametrize(
    "options",
    [BusOptions(cfg=["bad"]), BusOptions(cfg=[":true"]), BusOptions(mode="satellite")],
    ids=["cfg without colon", "cfg without key", "unknown mode"],
)
def test_bad_options_raise_value_error(options):
    with pytest.raises(ValueError):
        Bus(options, cell=TEST_CELL, service="bad")


@pytest.mark.parametrize(("cell", "service"), [("Bad", "svc"), ("c", "a/b"), ("c", ""), ("*", "svc")])
def test_bad_names_raise_value_error(cell, service):
    with pytest.raises(ValueError):
        Bus(BusOptions(), cell=cell, service=service)
