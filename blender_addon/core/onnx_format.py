"""A minimal ONNX reader and writer: the protobuf subset a MANN model needs.

The add-on must not depend on the `onnx` package (it is not bundled), yet the
trainer writes models and the numpy engine reads their weights. ONNX files are
protobuf messages, so this module encodes and decodes just the messages and
fields used here (field numbers from onnx.proto). Fields it does not know are
skipped by their wire type, so models written by torch.onnx or onnx read too.

Large tensors are sliced out of one memoryview of the file and turned into
arrays with np.frombuffer, so reading a 25 MB model costs a few milliseconds.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

# TensorProto.DataType values this module converts to and from numpy.
FLOAT, UINT8, INT8, INT32, INT64, FLOAT16, DOUBLE = 1, 2, 3, 6, 7, 10, 11
_NUMPY_DTYPES = {FLOAT: np.dtype("<f4"), UINT8: np.dtype("u1"), INT8: np.dtype("i1"), INT32: np.dtype("<i4"),
                 INT64: np.dtype("<i8"), FLOAT16: np.dtype("<f2"), DOUBLE: np.dtype("<f8")}
_ONNX_TYPES = {dtype.newbyteorder("="): code for code, dtype in _NUMPY_DTYPES.items()}

# AttributeProto.AttributeType values.
_ATTR_FLOAT, _ATTR_INT, _ATTR_STRING, _ATTR_TENSOR, _ATTR_FLOATS, _ATTR_INTS = 1, 2, 3, 4, 6, 7

# Protobuf wire types.
_VARINT, _FIXED64, _LEN, _FIXED32 = 0, 1, 2, 5


class OnnxFormatError(ValueError):
    """The bytes are not a well-formed ONNX model (or use a feature this reader lacks)."""


@dataclass
class Node:
    op_type: str
    inputs: list[str]
    outputs: list[str]
    name: str = ""
    attributes: dict[str, object] = field(default_factory=dict)
    domain: str = ""  # "" = ai.onnx; e.g. "com.microsoft" for onnxruntime's contrib operators


@dataclass
class ValueInfo:
    """A graph input or output: a tensor of `elem_type` whose dims are ints or symbolic names."""
    name: str
    elem_type: int = FLOAT
    shape: tuple[int | str | None, ...] = ()


@dataclass
class GraphInfo:
    """Everything `read_model` finds besides the initializers and the metadata."""
    name: str = ""
    nodes: list[Node] = field(default_factory=list)
    inputs: list[ValueInfo] = field(default_factory=list)
    outputs: list[ValueInfo] = field(default_factory=list)
    opset_imports: dict[str, int] = field(default_factory=dict)  # domain ("" = ai.onnx) -> version
    ir_version: int = 0
    producer_name: str = ""


# --------------------------------------------------------------------------- encoding

def _varint(value: int) -> bytes:
    if value < 0:  # int32/int64 negatives are ten-byte two's complement varints
        value += 1 << 64
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(number: int, wire: int) -> bytes:
    return _varint(number << 3 | wire)


def _int_field(number: int, value: int) -> bytes:
    return _key(number, _VARINT) + _varint(value)


def _len_field(number: int, payload: bytes) -> bytes:
    return b"".join((_key(number, _LEN), _varint(len(payload)), payload))


def _str_field(number: int, text: str) -> bytes:
    return _len_field(number, text.encode("utf-8"))


def _len_field_parts(number: int, parts: list) -> list:
    """_len_field of the parts' concatenation, left as parts: a model's tensors are copied once,
    into the final bytes, not once per enclosing message (the engine encodes models at load)."""
    return [_key(number, _LEN), _varint(sum(len(part) for part in parts)), *parts]


def _encode_tensor(name: str, array: np.ndarray) -> list:
    """The TensorProto as parts (bytes, and a byte view of the array's data)."""
    array = np.asarray(array)
    code = _ONNX_TYPES.get(array.dtype.newbyteorder("="))
    if code is None:
        raise OnnxFormatError(f"tensor '{name}' has unsupported dtype {array.dtype}")
    data = memoryview(np.ascontiguousarray(array, dtype=_NUMPY_DTYPES[code]).reshape(-1)).cast("B")
    # dims is a proto2 repeated field without [packed]: one key per dimension.
    parts = [_int_field(1, d) for d in array.shape]
    return parts + [_int_field(2, code), _str_field(8, name), *_len_field_parts(9, [data])]


def _encode_attribute(name: str, value: object) -> bytes:
    head = _str_field(1, name)
    if isinstance(value, (bool, int, np.integer)):
        return head + _int_field(20, _ATTR_INT) + _int_field(3, int(value))
    if isinstance(value, (float, np.floating)):
        return head + _int_field(20, _ATTR_FLOAT) + _key(2, _FIXED32) + struct.pack("<f", value)
    if isinstance(value, str):
        return head + _int_field(20, _ATTR_STRING) + _len_field(4, value.encode("utf-8"))
    if isinstance(value, (list, tuple)) and all(isinstance(v, (int, np.integer)) for v in value):
        return head + _int_field(20, _ATTR_INTS) + b"".join(_int_field(8, int(v)) for v in value)
    if isinstance(value, (list, tuple)) and all(isinstance(v, (float, np.floating)) for v in value):
        return head + _int_field(20, _ATTR_FLOATS) + b"".join(
            _key(7, _FIXED32) + struct.pack("<f", v) for v in value)
    raise OnnxFormatError(f"attribute '{name}' has unsupported value {value!r}")


def _encode_node(node: Node) -> bytes:
    parts = [_str_field(1, name) for name in node.inputs]
    parts += [_str_field(2, name) for name in node.outputs]
    if node.name:
        parts.append(_str_field(3, node.name))
    parts.append(_str_field(4, node.op_type))
    parts += [_len_field(5, _encode_attribute(k, v)) for k, v in node.attributes.items()]
    if node.domain:
        parts.append(_str_field(7, node.domain))
    return b"".join(parts)


def _encode_value_info(info: ValueInfo) -> bytes:
    dims = b"".join(_len_field(1, _str_field(2, d) if isinstance(d, str)
                               else b"" if d is None else _int_field(1, d)) for d in info.shape)
    tensor_type = _int_field(1, info.elem_type) + _len_field(2, dims)
    return _str_field(1, info.name) + _len_field(2, _len_field(1, tensor_type))


def encode_model(nodes: list[Node], initializers: dict[str, np.ndarray], inputs: list[ValueInfo],
                 outputs: list[ValueInfo], metadata: dict[str, str], *, opset: int = 17,
                 ir_version: int = 8, producer_name: str = "mann_authoring",
                 graph_name: str = "mann", domain_opsets: dict[str, int] | None = None) -> bytes:
    """The model as bytes; domain_opsets: the opset versions of the other operator domains
    its nodes use (e.g. {"com.microsoft": 1})."""
    graph = [_len_field(1, _encode_node(n)) for n in nodes]
    graph.append(_str_field(2, graph_name))
    for k, v in initializers.items():
        graph += _len_field_parts(5, _encode_tensor(k, v))
    graph += [_len_field(11, _encode_value_info(v)) for v in inputs]
    graph += [_len_field(12, _encode_value_info(v)) for v in outputs]
    model = [_int_field(1, ir_version), _str_field(2, producer_name),
             *_len_field_parts(7, graph),
             _len_field(8, _str_field(1, "") + _int_field(2, opset))]
    model += [_len_field(8, _str_field(1, domain) + _int_field(2, version))
              for domain, version in (domain_opsets or {}).items()]
    model += [_len_field(14, _str_field(1, k) + _str_field(2, v)) for k, v in metadata.items()]
    return b"".join(model)


def write_model(path: str | os.PathLike, nodes: list[Node], initializers: dict[str, np.ndarray],
                inputs: list[ValueInfo], outputs: list[ValueInfo], metadata: dict[str, str],
                **options) -> None:
    """Write an ONNX model; `options` go to `encode_model` (opset, ir_version, producer_name)."""
    data = encode_model(nodes, initializers, inputs, outputs, metadata, **options)
    # Write beside the target and rename, so a crash never leaves half a model behind.
    temp = f"{os.fspath(path)}.partial"
    with open(temp, "wb") as f:
        f.write(data)
    os.replace(temp, path)


# --------------------------------------------------------------------------- decoding

def _read_varint(buf: memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while pos < len(buf):
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise OnnxFormatError("malformed varint")
    raise OnnxFormatError("truncated data")


def _fields(buf: memoryview) -> Iterator[tuple[int, int, int | memoryview]]:
    """Yield (field number, wire type, value): an int for varints, a memoryview otherwise."""
    pos, end = 0, len(buf)
    while pos < end:
        key, pos = _read_varint(buf, pos)
        number, wire = key >> 3, key & 7
        if number == 0:
            raise OnnxFormatError("invalid field number 0")
        if wire == _VARINT:
            value, pos = _read_varint(buf, pos)
        elif wire in (_FIXED64, _FIXED32, _LEN):
            if wire == _LEN:
                size, pos = _read_varint(buf, pos)
            else:
                size = 8 if wire == _FIXED64 else 4
            if pos + size > end:
                raise OnnxFormatError("truncated data")
            value, pos = buf[pos:pos + size], pos + size
        else:
            raise OnnxFormatError(f"unsupported wire type {wire}")
        yield number, wire, value


def _signed(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def _text(value: int | memoryview) -> str:
    if not isinstance(value, memoryview):
        raise OnnxFormatError("a string field has the wrong wire type")
    try:
        return bytes(value).decode("utf-8")
    except UnicodeDecodeError:
        raise OnnxFormatError("a string field is not valid UTF-8") from None


def _int(value: int | memoryview) -> int:
    if isinstance(value, memoryview):
        raise OnnxFormatError("an integer field has the wrong wire type")
    return _signed(value)


def _ints(wire: int, value: int | memoryview) -> list[int]:
    """A repeated integer field, which may come packed (one LEN field) or one value per key."""
    if wire == _VARINT:
        return [_signed(value)]
    if wire != _LEN:
        raise OnnxFormatError("an integer list has the wrong wire type")
    out, pos = [], 0
    while pos < len(value):
        item, pos = _read_varint(value, pos)
        out.append(_signed(item))
    return out


def _message(value: int | memoryview) -> memoryview:
    if not isinstance(value, memoryview):
        raise OnnxFormatError("a message field has the wrong wire type")
    return value


def _decode_tensor(buf: memoryview) -> tuple[str, np.ndarray]:
    name, dims, code, raw, location = "", [], FLOAT, None, 0
    float_data, int_data, double_data = [], [], []
    for number, wire, value in _fields(buf):
        if number == 1:
            dims += _ints(wire, value)
        elif number == 2:
            code = _int(value)
        elif number == 8:
            name = _text(value)
        elif number == 9:
            raw = _message(value)
        elif number == 14:
            location = _int(value)
        elif number == 4:  # float_data: packed floats, or one fixed32 per key
            float_data.append(value)
        elif number in (5, 7):  # int32_data (also float16 bits) / int64_data
            int_data += _ints(wire, value)
        elif number == 10:
            double_data.append(value)
    if location == 1:
        raise OnnxFormatError(f"tensor '{name}' keeps its data in an external file")
    dtype = _NUMPY_DTYPES.get(code)
    if dtype is None:
        raise OnnxFormatError(f"tensor '{name}' has unsupported data type {code}")
    if raw is not None:
        if len(raw) % dtype.itemsize:
            raise OnnxFormatError(f"tensor '{name}' has a truncated payload")
        flat = np.frombuffer(raw, dtype=dtype)
    elif float_data:
        flat = np.frombuffer(b"".join(float_data), dtype="<f4")
    elif double_data:
        flat = np.frombuffer(b"".join(double_data), dtype="<f8")
    elif code == FLOAT16:
        flat = np.array(int_data, dtype=np.uint16).view(np.float16)
    else:
        flat = np.array(int_data, dtype=dtype)
    if flat.size != int(np.prod(dims, dtype=np.int64)):
        raise OnnxFormatError(f"tensor '{name}' holds {flat.size} values for shape {tuple(dims)}")
    # The copy gives an aligned, writable, native-order array that does not pin the file buffer.
    return name, flat.reshape(dims).astype(dtype.newbyteorder("="), copy=True)


def _decode_attribute(buf: memoryview) -> tuple[str, object]:
    name, kind, scalars, ints = "", 0, {}, []
    floats: list[float] = []
    for number, wire, value in _fields(buf):
        if number == 1:
            name = _text(value)
        elif number == 20:
            kind = _int(value)
        elif number == 2 and wire == _FIXED32:
            scalars[_ATTR_FLOAT] = struct.unpack("<f", value)[0]
        elif number == 3:
            scalars[_ATTR_INT] = _int(value)
        elif number == 4:
            scalars[_ATTR_STRING] = _text(value)
        elif number == 5:
            scalars[_ATTR_TENSOR] = _decode_tensor(_message(value))[1]
        elif number == 7:
            floats += (struct.unpack(f"<{len(value) // 4}f", value) if wire == _LEN
                       else struct.unpack("<f", value))
        elif number == 8:
            ints += _ints(wire, value)
    if kind == _ATTR_INTS:
        return name, ints
    if kind == _ATTR_FLOATS:
        return name, list(floats)
    return name, scalars.get(kind)  # None for kinds not read here (graphs, strings lists)


def _decode_node(buf: memoryview) -> Node:
    node = Node(op_type="", inputs=[], outputs=[])
    for number, _, value in _fields(buf):
        if number == 1:
            node.inputs.append(_text(value))
        elif number == 2:
            node.outputs.append(_text(value))
        elif number == 3:
            node.name = _text(value)
        elif number == 4:
            node.op_type = _text(value)
        elif number == 5:
            key, attr = _decode_attribute(_message(value))
            node.attributes[key] = attr
        elif number == 7:
            node.domain = _text(value)
    return node


def _decode_value_info(buf: memoryview) -> ValueInfo:
    info = ValueInfo(name="", elem_type=0)
    shape: list[int | str | None] = []
    for number, _, value in _fields(buf):
        if number == 1:
            info.name = _text(value)
        elif number == 2:
            for n_type, _, type_value in _fields(_message(value)):
                if n_type != 1:  # only tensor types
                    continue
                for n_tensor, _, tensor_value in _fields(_message(type_value)):
                    if n_tensor == 1:
                        info.elem_type = _int(tensor_value)
                    elif n_tensor == 2:
                        for n_dim, _, dim in _fields(_message(tensor_value)):
                            if n_dim == 1:
                                shape.append(_decode_dim(_message(dim)))
    info.shape = tuple(shape)
    return info


def _decode_dim(buf: memoryview) -> int | str | None:
    dim: int | str | None = None
    for number, _, value in _fields(buf):
        if number == 1:
            dim = _int(value)
        elif number == 2:
            dim = _text(value)
    return dim


def decode_model(data: bytes | bytearray | memoryview
                 ) -> tuple[dict[str, np.ndarray], dict[str, str], GraphInfo]:
    """Parse ONNX model bytes into (initializers, metadata_props, graph info)."""
    buf = memoryview(data).cast("B")
    info, initializers, metadata = GraphInfo(), {}, {}
    graph_seen = False
    for number, _, value in _fields(buf):
        if number == 1:
            info.ir_version = _int(value)
        elif number == 2:
            info.producer_name = _text(value)
        elif number == 8:
            domain, version = "", 0
            for n, _, v in _fields(_message(value)):
                if n == 1:
                    domain = _text(v)
                elif n == 2:
                    version = _int(v)
            info.opset_imports[domain] = version
        elif number == 14:
            entry = {n: _text(v) for n, _, v in _fields(_message(value)) if n in (1, 2)}
            metadata[entry.get(1, "")] = entry.get(2, "")
        elif number == 7:
            graph_seen = True
            for n, _, v in _fields(_message(value)):
                if n == 1:
                    info.nodes.append(_decode_node(_message(v)))
                elif n == 2:
                    info.name = _text(v)
                elif n == 5:
                    name, array = _decode_tensor(_message(v))
                    initializers[name] = array
                elif n == 11:
                    info.inputs.append(_decode_value_info(_message(v)))
                elif n == 12:
                    info.outputs.append(_decode_value_info(_message(v)))
    if not graph_seen:
        raise OnnxFormatError("it has no graph")
    return initializers, metadata, info


def read_model(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, str], GraphInfo]:
    """Read an ONNX file: (initializers by name, metadata_props, graph info).

    Raises OSError if the file cannot be read and OnnxFormatError if it is not ONNX.
    """
    with open(path, "rb") as f:
        data = f.read()
    return decode_model(data)
