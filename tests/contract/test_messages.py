"""The wire contract of every message in ``proto.registry()``.

Each test is parametrized over the registry, so a new message type is covered the moment it is defined:
its example comes from ``examples.example`` (built from the type information), not from a hand-written
list.
"""

from __future__ import annotations

import json
import random
import re
import typing

import msgpack
import msgspec
import numpy as np
import pytest
from tests.contract.examples import example
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import proto
from proto import display
from proto.base import Message

REGISTRY = proto.registry()
SCHEMAS = sorted(REGISTRY)
SCHEMA_RE = re.compile(
    r"^hrc/(?P<area>[a-z][a-z0-9_]*)/v(?P<version>[1-9][0-9]*)/(?P<name>[A-Z][A-Za-z0-9]*)$"
)

every_type = pytest.mark.parametrize("cls", [REGISTRY[s] for s in SCHEMAS], ids=SCHEMAS)

fuzz = settings(
    max_examples=40,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _all_message_classes(cls: type = Message) -> list[type]:
    found = []
    for sub in cls.__subclasses__():
        found.append(sub)
        found.extend(_all_message_classes(sub))
    return found


def _accepts(value: object, type_: object) -> bool:
    """Whether MessagePack ``value`` decodes as ``type_`` (the decoder's own rules, on the wire)."""
    try:
        msgspec.msgpack.decode(msgpack.packb(value), type=type_)
    except msgspec.ValidationError:
        return False
    return True


def _wrong_value_for(type_: object) -> object:
    for candidate in ("not-a-valid-value", 12345, [[1, 2], [3]], {"k": None}):
        if not _accepts(candidate, type_):
            return candidate
    raise AssertionError(f"no value found that {type_!r} rejects")


def _assert_rejected(data: bytes, cls: type[Message]) -> proto.DecodeError:
    with pytest.raises(proto.DecodeError) as info:
        proto.decode(data, cls)
    assert isinstance(info.value.reason, str) and info.value.reason
    return info.value


def _decode_outcomes(data: bytes, cls: type[Message]) -> list[tuple[Message | None, proto.DecodeError | None]]:
    """``data`` decoded as ``cls`` and by its tag: each a message or the DecodeError it raised (any other
    exception propagates: arbitrary bytes must give one or the other, nothing else)."""
    out: list[tuple[Message | None, proto.DecodeError | None]] = []
    for decode in (lambda: proto.decode(data, cls), lambda: proto.decode_any(data)):
        try:
            out.append((decode(), None))
        except proto.DecodeError as exc:
            out.append((None, exc))
    return out


def _round_trips(msg: Message) -> bool:
    """Encoding a decoded message and decoding it again gives the same bytes (bytes, not structs: a fuzzed
    float may be NaN)."""
    again = proto.encode(msg)
    return proto.encode(proto.decode(again, type(msg))) == again


# --------------------------------------------------------------------------------------------------
# The registry and schema names


def test_registry_holds_every_message_class_and_proto_exports_them():
    classes = [
        c for c in _all_message_classes() if c.__module__.startswith("proto.") and c.__name__ != "_NoSchema"
    ]
    assert len(REGISTRY) >= 20
    assert sorted(proto.schema_of(c) for c in classes) == SCHEMAS
    for schema, cls in REGISTRY.items():
        assert proto.schema_of(cls) == schema
        assert getattr(proto, cls.__name__) is cls, f"proto does not export {cls.__name__}"
        assert cls.__name__ in proto.__all__


def test_schema_names_are_unique():
    tags = [proto.schema_of(c) for c in _all_message_classes()]
    duplicates = sorted({t for t in tags if tags.count(t) > 1})
    assert not duplicates, f"schema names used by more than one class: {duplicates}"


@every_type
def test_schema_name_is_versioned_and_names_the_type(cls):
    schema = proto.schema_of(cls)
    m = SCHEMA_RE.match(schema)
    assert m, f"{schema!r} is not hrc/<area>/v<N>/<TypeName>"
    assert m["name"] == cls.__name__
    assert cls.__struct_config__.tag_field == "schema"
    assert "schema" not in cls.__struct_fields__


@every_type
def test_schema_of_instance_equals_schema_of_class(cls):
    assert proto.schema_of(example(cls)) == proto.schema_of(cls)


def test_schema_of_refuses_untagged_structs():
    with pytest.raises(TypeError):
        proto.schema_of(proto.Header)


# --------------------------------------------------------------------------------------------------
# Encoding round trips


@every_type
def test_round_trip(cls):
    msg = example(cls)
    data = proto.encode(msg)
    assert isinstance(data, bytes)
    assert proto.decode(data, cls) == msg
    assert proto.decode(bytearray(data), cls) == msg
    assert proto.decode(memoryview(data), cls) == msg
    got = proto.decode_any(data)
    assert type(got) is cls and got == msg
    assert proto.encode(got) == data


@every_type
@fuzz
@given(seed=st.integers(0, 2**32 - 1))
def test_round_trip_of_varied_examples(cls, seed):
    msg = example(cls, random.Random(seed))
    data = proto.encode(msg)
    assert proto.decode(data, cls) == msg
    assert proto.decode_any(data) == msg


@every_type
def test_plain_msgpack_reads_a_map_with_schema_and_field_names(cls):
    try:
        raw = msgpack.unpackb(proto.encode(example(cls)), raw=False)
    except ValueError as exc:  # msgpack's default strict_map_key refuses maps keyed by anything but str
        pytest.fail(f"plain msgpack.unpackb cannot read {proto.schema_of(cls)}: {exc}")
    assert isinstance(raw, dict)
    assert raw["schema"] == proto.schema_of(cls)
    assert set(raw) == {"schema", *cls.__struct_fields__}
    if "header" in raw:
        assert set(raw["header"]) == set(proto.Header.__struct_fields__)


@every_type
def test_unknown_fields_are_ignored_for_forward_compatibility(cls):
    msg = example(cls)
    raw = msgpack.unpackb(proto.encode(msg), raw=False, strict_map_key=False)
    raw["a_field_from_the_future"] = {"nested": [1, 2, 3]}
    assert proto.decode(msgpack.packb(raw), cls) == msg


# --------------------------------------------------------------------------------------------------
# Rejections


@every_type
def test_decoding_as_another_type_names_the_schema(cls):
    schema = proto.schema_of(cls)
    data = proto.encode(example(cls))
    for other in REGISTRY.values():
        if other is cls:
            continue
        exc = _assert_rejected(data, other)
        assert schema in exc.reason, exc.reason
        assert exc.schema == schema


@every_type
def test_missing_schema_and_unknown_schema_are_rejected(cls):
    raw = msgpack.unpackb(proto.encode(example(cls)), raw=False, strict_map_key=False)
    del raw["schema"]
    _assert_rejected(msgpack.packb(raw), cls)
    with pytest.raises(proto.DecodeError):
        proto.decode_any(msgpack.packb(raw))
    raw["schema"] = "hrc/none/v0/NoSchema"
    _assert_rejected(msgpack.packb(raw), cls)
    with pytest.raises(proto.DecodeError):
        proto.decode_any(msgpack.packb(raw))
    raw["schema"] = proto.schema_of(cls).replace("/v", "/v9")
    exc = _assert_rejected(msgpack.packb(raw), cls)
    assert exc.schema == raw["schema"]


@every_type
def test_truncated_bytes_raise_decode_error(cls):
    data = proto.encode(example(cls))
    if len(data) <= 4096:
        lengths = range(len(data))
    else:
        lengths = sorted(random.Random(0).sample(range(len(data)), 512))
    for n in lengths:
        with pytest.raises(proto.DecodeError):
            proto.decode(data[:n], cls)
        with pytest.raises(proto.DecodeError):
            proto.decode_any(data[:n])


@every_type
def test_trailing_bytes_raise_decode_error(cls):
    data = proto.encode(example(cls))
    for tail in (b"\x00", b"\xc0", data):
        _assert_rejected(data + tail, cls)
        with pytest.raises(proto.DecodeError):
            proto.decode_any(data + tail)


@every_type
@fuzz
@given(data=st.binary(max_size=512))
def test_random_bytes_decode_or_raise_decode_error(cls, data):
    (typed, typed_error), (tagged, tagged_error) = _decode_outcomes(data, cls)
    assert typed_error.reason if typed is None else type(typed) is cls and _round_trips(typed)
    assert tagged_error.reason if tagged is None else proto.schema_of(tagged) in REGISTRY and _round_trips(tagged)


@every_type
@fuzz
@given(edits=st.lists(st.tuples(st.integers(0, 2**16), st.integers(0, 255)), min_size=1, max_size=6))
def test_corrupted_bytes_decode_or_raise_decode_error(cls, edits):
    data = bytearray(proto.encode(example(cls)))
    for pos, value in edits:
        data[pos % len(data)] = value
    (typed, typed_error), (tagged, tagged_error) = _decode_outcomes(bytes(data), cls)
    assert typed_error.reason if typed is None else type(typed) is cls and _round_trips(typed)
    assert tagged_error.reason if tagged is None else proto.schema_of(tagged) in REGISTRY and _round_trips(tagged)


def _field_cases():
    for schema in SCHEMAS:
        cls = REGISTRY[schema]
        for f in msgspec.structs.fields(cls):
            yield pytest.param(cls, f, id=f"{schema}.{f.name}")


@pytest.mark.parametrize(("cls", "field"), list(_field_cases()))
def test_wrong_field_type_is_rejected_and_named(cls, field):
    raw = msgpack.unpackb(proto.encode(example(cls)), raw=False, strict_map_key=False)
    raw[field.encode_name] = _wrong_value_for(field.type)
    data = msgpack.packb(raw)
    exc = _assert_rejected(data, cls)
    assert f"$.{field.encode_name}" in exc.reason, exc.reason
    assert exc.schema == proto.schema_of(cls)
    with pytest.raises(proto.DecodeError):
        proto.decode_any(data)


@pytest.mark.parametrize(("cls", "field"), list(_field_cases()))
def test_missing_required_field_is_rejected(cls, field):
    required = field.default is msgspec.NODEFAULT and field.default_factory is msgspec.NODEFAULT
    raw = msgpack.unpackb(proto.encode(example(cls)), raw=False, strict_map_key=False)
    del raw[field.encode_name]
    if required:
        exc = _assert_rejected(msgpack.packb(raw), cls)
        assert field.encode_name in exc.reason
    else:
        got = proto.decode(msgpack.packb(raw), cls)
        default = field.default_factory() if field.default is msgspec.NODEFAULT else field.default
        assert getattr(got, field.name) == default


@pytest.mark.parametrize("where", ["in an unknown field", "in the header"])
def test_deeply_nested_payload_raises_decode_error(where):
    """A hostile payload nested deeper than the interpreter's recursion limit is still a DecodeError."""
    nested = b"\x91" * 100_000 + b"\xc0"  # [[[[...[nil]...]]]]
    schema = msgpack.packb("schema") + msgpack.packb(proto.schema_of(proto.Clock))
    name = b"\xa5extra" if where == "in an unknown field" else b"\xa6header"
    data = b"\x82" + schema + name + nested
    with pytest.raises(proto.DecodeError):
        proto.decode(data, proto.Clock)
    with pytest.raises(proto.DecodeError):
        proto.decode_any(data)


def test_non_map_top_levels_are_rejected():
    for value in (None, 1, "hrc/system/v1/Clock", [proto.schema_of(proto.Clock)], b"\x00"):
        data = msgpack.packb(value)
        _assert_rejected(data, proto.Clock)
        with pytest.raises(proto.DecodeError):
            proto.decode_any(data)


# --------------------------------------------------------------------------------------------------
# Field-name conventions

# Bare names of physical quantities: a field so named would not say its unit.
BARE_QUANTITIES = frozenset(
    "position velocity acceleration depth time timestamp stamp duration distance width height length "
    "force effort torque impulse speed angle radius period rate frequency size range xyz uv".split()
)
# Suffixes that spell a unit (or, for quaternions, the component order).
UNIT_SUFFIXES = (
    "_m", "_mm", "_rad", "_s", "_ns", "_n", "_nm", "_n_s", "_rad_s", "_rad_s2", "_px", "_hz", "_xyzw"
)
# Float fields that are dimensionless by nature.
DIMENSIONLESS = frozenset(
    {"confidence", "score", "speed_scale", "probabilities", "real_time_factor", "normal", "distortion"}
)


def _struct_fields_reachable():
    """(owner, field name, msgspec.inspect type) of every struct reachable from a registered message."""
    seen, out = set(), []

    def walk(t):
        if isinstance(t, msgspec.inspect.StructType):
            if t.cls in seen:
                return
            seen.add(t.cls)
            for f in t.fields:
                out.append((t.cls.__name__, f.name, f.type))
                walk(f.type)
            return
        for attr in ("item_type", "item_types", "types", "key_type", "value_type"):
            sub = getattr(t, attr, None)
            for s in sub if isinstance(sub, tuple) else (() if sub is None else (sub,)):
                walk(s)

    for schema in SCHEMAS:
        walk(msgspec.inspect.type_info(REGISTRY[schema]))
    return out


def _carries_float(t) -> bool:
    mi = msgspec.inspect
    if isinstance(t, mi.FloatType):
        return True
    if isinstance(t, mi.DictType):
        return _carries_float(t.value_type)
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return _carries_float(t.item_type)
    if isinstance(t, (mi.TupleType, mi.UnionType)):
        return any(_carries_float(s) for s in (t.item_types if isinstance(t, mi.TupleType) else t.types))
    return False


def test_no_field_is_a_bare_physical_quantity():
    bare = [f"{owner}.{name}" for owner, name, _ in _struct_fields_reachable() if name in BARE_QUANTITIES]
    assert not bare, f"fields that do not spell their unit: {bare}"


def test_float_fields_spell_their_unit_or_are_dimensionless():
    offenders = [
        f"{owner}.{name}"
        for owner, name, t in _struct_fields_reachable()
        if _carries_float(t) and not name.endswith(UNIT_SUFFIXES) and name not in DIMENSIONLESS
    ]
    assert not offenders, f"float fields without a unit suffix: {offenders}"


def test_timestamps_are_integer_nanoseconds_and_durations_seconds():
    mi = msgspec.inspect
    for owner, name, t in _struct_fields_reachable():
        if name.endswith("_ns"):
            assert isinstance(t, mi.IntType), f"{owner}.{name} must be an int of nanoseconds"
        elif "time" in name.split("_") and not name.endswith("_factor"):
            assert name.endswith("_s") and isinstance(t, mi.FloatType), f"{owner}.{name}: *_time_ns or *_s"


def test_header_spells_its_clocks():
    fields = set(proto.Header.__struct_fields__)
    assert {"cell_id", "source", "seq", "capture_time_ns", "publish_time_ns", "frame_id"} <= fields


# --------------------------------------------------------------------------------------------------
# Display


@every_type
def test_readable_is_json_with_buffers_summarised(cls):
    msg = example(cls)
    text = display.zenoh_cli_decoder("hrc/x/y/z", proto.encode(msg))
    shown = json.loads(text)
    assert shown["schema"] == proto.schema_of(cls)
    assert set(shown) == {"schema", *cls.__struct_fields__}
    for name in cls.__struct_fields__:
        if isinstance(getattr(msg, name), bytes):
            assert shown[name] == f"<{len(getattr(msg, name))} bytes>"


def test_readable_shortens_long_lists():
    msg = proto.JointState(header=proto.Header(), arm="left", position_rad=[float(i) for i in range(100)])
    shown = display.readable(msg)
    assert shown["position_rad"][:12] == [float(i) for i in range(12)]
    assert len(shown["position_rad"]) == 13 and "88 more" in shown["position_rad"][-1]


def test_cli_decoder_reports_garbage_instead_of_raising():
    shown = json.loads(display.zenoh_cli_decoder("hrc/x/y/z", b"\xc1garbage"))
    assert shown["bytes"] == 8 and shown["error"]


# --------------------------------------------------------------------------------------------------
# Numpy helpers of the image messages

H0 = proto.Header()


def _rgb(h=3, w=5):
    return np.arange(h * w * 3, dtype=np.uint8).reshape(h, w, 3)


def _depth(h=3, w=5):
    return (np.arange(h * w, dtype=np.uint16) * 4099).reshape(h, w)  # spans the whole uint16 range


def _through_wire(msg):
    return proto.decode(proto.encode(msg), type(msg))


def test_image_round_trips_an_array():
    rgb = _rgb()
    img = _through_wire(proto.Image.from_array(rgb, header=H0, camera_id="cam0"))
    assert (img.width_px, img.height_px, img.encoding) == (5, 3, "rgb8")
    assert len(img.data) == 3 * 5 * 3
    out = img.array()
    assert out.dtype == np.uint8 and out.shape == (3, 5, 3)
    np.testing.assert_array_equal(out, rgb)
    assert out[0, 1, 0] == rgb[0, 1, 0] == 3  # row-major, red first


def test_image_from_a_non_contiguous_view():
    rgb = _rgb(6, 8)[::2, 1::3]
    np.testing.assert_array_equal(proto.Image.from_array(rgb, header=H0, camera_id="c").array(), rgb)


@pytest.mark.parametrize(
    "bad",
    [
        np.zeros((3, 5, 3), np.uint16),
        np.zeros((3, 5, 3), np.float32),
        np.zeros((3, 5), np.uint8),
        np.zeros((3, 5, 4), np.uint8),
    ],
    ids=["uint16", "float32", "HxW", "HxWx4"],
)
def test_image_rejects_wrong_arrays(bad):
    with pytest.raises(ValueError):
        proto.Image.from_array(bad, header=H0, camera_id="cam0")


def test_image_array_rejects_a_buffer_of_the_wrong_size():
    img = proto.Image(header=H0, camera_id="c", width_px=5, height_px=3, data=bytes(44))
    with pytest.raises(ValueError):
        img.array()
    with pytest.raises(ValueError):
        proto.Image(header=H0, camera_id="c", width_px=5, height_px=3, data=bytes(46)).array()


def test_depth_image_round_trips_little_endian_millimetres():
    depth = _depth()
    msg = _through_wire(proto.DepthImage.from_array(depth, header=H0, camera_id="cam0"))
    assert (msg.width_px, msg.height_px) == (5, 3)
    assert msg.depth_mm[2:4] == (4099).to_bytes(2, "little")
    out = msg.array()
    assert out.shape == (3, 5) and out.dtype.kind == "u" and out.dtype.itemsize == 2
    np.testing.assert_array_equal(out, depth)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((3, 5), np.uint8), np.zeros((3, 5), np.float32), np.zeros((3, 5, 1), np.uint16)],
    ids=["uint8", "float32", "HxWx1"],
)
def test_depth_image_rejects_wrong_arrays(bad):
    with pytest.raises(ValueError):
        proto.DepthImage.from_array(bad, header=H0, camera_id="cam0")
    with pytest.raises(ValueError):
        proto.SegmentationImage.from_array(bad, header=H0, camera_id="cam0", labels=[])


def test_depth_image_array_rejects_a_buffer_of_the_wrong_size():
    with pytest.raises(ValueError):
        proto.DepthImage(header=H0, camera_id="c", width_px=5, height_px=3, depth_mm=bytes(29)).array()
    with pytest.raises(ValueError):
        proto.DepthImage(header=H0, camera_id="c", width_px=5, height_px=3, depth_mm=bytes(15)).array()


def test_segmentation_image_round_trips_ids_and_labels():
    ids = np.array([[0, 1, 1], [2, 0, 65535]], np.uint16)
    labels = [proto.SegmentLabel(id=i, class_name=n) for i, n in ((1, "box"), (2, "hand"), (65535, "other"))]
    msg = _through_wire(proto.SegmentationImage.from_array(ids, header=H0, camera_id="cam0", labels=labels))
    assert (msg.width_px, msg.height_px) == (3, 2)
    assert msg.labels == labels
    np.testing.assert_array_equal(msg.array(), ids)
    with pytest.raises(ValueError):
        proto.SegmentationImage(header=H0, camera_id="c", width_px=3, height_px=2, ids=bytes(6)).array()


def test_rgbd_frame_round_trips_both_arrays():
    rgb, depth = _rgb(), _depth()
    msg = _through_wire(proto.RgbdFrame.from_arrays(rgb, depth, header=H0, camera_id="cam0"))
    assert (msg.width_px, msg.height_px) == (5, 3)
    np.testing.assert_array_equal(msg.rgb_array(), rgb)
    np.testing.assert_array_equal(msg.depth_array(), depth)


def test_rgbd_frame_rejects_mismatched_or_wrong_arrays():
    with pytest.raises(ValueError):
        proto.RgbdFrame.from_arrays(_rgb(3, 5), _depth(3, 4), header=H0, camera_id="c")
    with pytest.raises(ValueError):
        proto.RgbdFrame.from_arrays(_rgb(3, 5), _depth().astype(np.float32), header=H0, camera_id="c")
    with pytest.raises(ValueError):
        proto.RgbdFrame.from_arrays(_rgb().astype(np.uint16), _depth(), header=H0, camera_id="c")
    good = proto.RgbdFrame.from_arrays(_rgb(), _depth(), header=H0, camera_id="c")
    with pytest.raises(ValueError):
        msgspec.structs.replace(good, rgb=good.rgb[:-1]).rgb_array()
    with pytest.raises(ValueError):
        msgspec.structs.replace(good, depth_mm=memoryview(bytes(good.depth_mm) + b"\x00\x00")).depth_array()


def test_camera_info_matrix():
    info = proto.CameraInfo(
        header=H0, camera_id="c", width_px=640, height_px=480, fx_px=500.0, fy_px=510.0, cx_px=320.0, cy_px=240.0
    )
    np.testing.assert_array_equal(info.matrix(), [[500.0, 0, 320.0], [0, 510.0, 240.0], [0, 0, 1]])


@every_type
def test_every_message_has_a_header_first(cls):
    """Publishers stamp ``msg.header``; every top-level message must carry one, as its first field."""
    assert cls.__struct_fields__[0] == "header"
    assert typing.get_type_hints(cls)["header"] is proto.Header
