"""ONNX models written as protobuf wire format by hand: node, tensor, attribute and graph records in,
the bytes of a ``ModelProto`` out, for ``onnxruntime.InferenceSession``.

The ``onnx`` package is not part of this environment (``torch.onnx.export`` needs it); the project's
networks are small and fixed, so their exporters (``services.intent.model``, ``services.perception.net``)
spell their graphs node by node with these helpers, and their tests check onnxruntime's output against
torch's. Field numbers are those of ``onnx/onnx.proto``; a value that protobuf writes as a varint is
written so, negative int64 values as their two's complement.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

OPSET = 17
IR_VERSION = 8
"""The IR version that goes with opset 17."""
FLOAT, INT64 = 1, 7
"""``TensorProto.DataType`` of float32 and int64."""
_ATTR_FLOAT, _ATTR_INT, _ATTR_STRING, _ATTR_INTS = 1, 2, 3, 7  # AttributeProto.AttributeType


def varint(n: int) -> bytes:
    """``n`` as a protobuf varint (int64 range; negative values as two's complement, 10 bytes)."""
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def int_field(number: int, value: int) -> bytes:
    """Field ``number`` holding the integer ``value`` (wire type 0)."""
    return varint(number << 3) + varint(value)


def bytes_field(number: int, value: bytes | str) -> bytes:
    """Field ``number`` holding ``value`` (a string as UTF-8, or an embedded message; wire type 2)."""
    data = value.encode() if isinstance(value, str) else value
    return varint(number << 3 | 2) + varint(len(data)) + data


def tensor(name: str, array: np.ndarray) -> bytes:
    """A ``TensorProto`` named ``name`` with the float32 or int64 ``array`` as little-endian raw data."""
    array = np.ascontiguousarray(array)
    try:
        dtype = {np.dtype(np.float32): FLOAT, np.dtype(np.int64): INT64}[array.dtype]
    except KeyError:
        raise ValueError(f"tensor {name!r}: dtype {array.dtype} (only float32 and int64 are written)") from None
    dims = b"".join(int_field(1, d) for d in array.shape)
    raw = array.astype(array.dtype.newbyteorder("<")).tobytes()
    return dims + int_field(2, dtype) + bytes_field(8, name) + bytes_field(9, raw)


def attribute(name: str, value: int | float | str | list[int]) -> bytes:
    """An ``AttributeProto``: an int (or bool), a float, a string or a list of ints."""
    head = bytes_field(1, name)
    if isinstance(value, bool) or isinstance(value, int):
        return head + int_field(3, int(value)) + int_field(20, _ATTR_INT)
    if isinstance(value, float):
        return head + varint(2 << 3 | 5) + struct.pack("<f", value) + int_field(20, _ATTR_FLOAT)
    if isinstance(value, str):
        return head + bytes_field(4, value) + int_field(20, _ATTR_STRING)
    return head + b"".join(int_field(8, int(v)) for v in value) + int_field(20, _ATTR_INTS)


def node(op: str, inputs: list[str], outputs: list[str], name: str, **attrs: Any) -> bytes:
    """A ``NodeProto`` of operator ``op`` (default domain) with its attributes as keyword arguments."""
    body = b"".join(bytes_field(1, i) for i in inputs) + b"".join(bytes_field(2, o) for o in outputs)
    body += bytes_field(3, name) + bytes_field(4, op)
    body += b"".join(bytes_field(5, attribute(k, v)) for k, v in attrs.items())
    return body


def value_info(name: str, dims: list[int | str]) -> bytes:
    """A float32 ``ValueInfoProto``; a str in ``dims`` is a named (dynamic) axis."""
    shape = b"".join(
        bytes_field(1, bytes_field(2, d) if isinstance(d, str) else int_field(1, d)) for d in dims
    )
    tensor_type = int_field(1, FLOAT) + bytes_field(2, shape)
    return bytes_field(1, name) + bytes_field(2, bytes_field(1, tensor_type))


def model(nodes: list[bytes], initialisers: list[bytes], inputs: list[bytes], outputs: list[bytes], *,
          graph_name: str, model_version: str, doc: str = "") -> bytes:
    """A ``ModelProto`` (producer "hrcell", opset ``OPSET``) of one graph: ``node`` records in execution
    order, ``tensor`` records of its weights, ``value_info`` records of its inputs and outputs."""
    graph = b"".join(bytes_field(1, n) for n in nodes) + bytes_field(2, graph_name)
    graph += b"".join(bytes_field(5, t) for t in initialisers)
    graph += b"".join(bytes_field(11, v) for v in inputs)
    graph += b"".join(bytes_field(12, v) for v in outputs)
    opset = bytes_field(1, "") + int_field(2, OPSET)
    out = int_field(1, IR_VERSION) + bytes_field(2, "hrcell") + bytes_field(3, model_version)
    if doc:
        out += bytes_field(6, doc)
    return out + bytes_field(7, graph) + bytes_field(8, opset)
