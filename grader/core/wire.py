"""The plain-data wire format between the grader and the sandbox.

Everything that crosses the trust boundary is a *frame*: a JSON header plus
zero or more raw byte buffers (the contents of numpy arrays). Nothing is
pickled and nothing is evaluated: decoding a frame can only ever produce
``None``, ``bool``, ``int``, ``float``, ``str``, ``bytes``, ``list``,
``tuple``, ``dict``, ``fractions.Fraction``, ``numpy.ndarray`` of a numeric
dtype, numpy scalars, and :class:`Opaque` (a description of a value that could
not be sent, such as a student's own class).

Layout of one frame on the stream::

    u32 header length | header (UTF-8 JSON) | buffer 0 | buffer 1 | ...

The header holds ``"buffers": [len0, len1, ...]``. Values inside the header
use tagged objects (``{"__t": "ndarray", ...}``) for anything JSON has no
type for; every dict is tagged too, so a student's dict can never be
mistaken for a tag.

This module is imported on both sides of the boundary, so it depends only on
the standard library and numpy (imported only once a numpy value is sent or
received).
"""

from __future__ import annotations

import json
import math
import struct
import sys
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any, BinaryIO

if TYPE_CHECKING:
    import numpy as np

MAX_HEADER_BYTES = 32 * 1024 * 1024
MAX_BUFFER_BYTES = 512 * 1024 * 1024
MAX_DEPTH = 64
NOT_PLAIN_DATA = "the reply could not be sent as plain data"
"""How the student side says a value cannot cross to the grader (followed by the wire's reason)."""
MAX_INT_DIGITS = 4000
OPAQUE_REPR_CHARS = 300
_MAX_INT_BITS = int(MAX_INT_DIGITS * 3.3219)  # about MAX_INT_DIGITS decimal digits

_ORDER = "<" if sys.byteorder == "little" else ">"
# Numeric dtypes only: an object dtype would need pickle to cross. Written as numpy's ``dtype.str`` codes
# (native byte order), so that this module does not import numpy: a sandbox whose notebook never uses
# numpy does not load it (about 60 ms and 20 MB); numpy is imported when an array first arrives.
ALLOWED_DTYPES = frozenset({"|b1", "|i1", "|u1", *(f"{_ORDER}{kind}{size}" for kind, size in (
    ("i", 2), ("i", 4), ("i", 8), ("u", 2), ("u", 4), ("u", 8),
    ("f", 2), ("f", 4), ("f", 8), ("c", 8), ("c", 16)))})

_np: Any = None


def _loaded_numpy() -> Any:
    """numpy if this process has imported it, else ``None``: with no numpy, no value can be a numpy one."""
    global _np  # noqa: PLW0603 - cached once found
    if _np is None:
        _np = sys.modules.get("numpy")
    return _np


def _numpy() -> Any:
    """numpy, imported now if needed: a numpy value arrived."""
    global _np  # noqa: PLW0603
    if _np is None:
        import numpy  # noqa: PLC0415 - only when a numpy value arrives

        _np = numpy
    return _np

_HEADER_LEN = struct.Struct("<I")
# Bound once: the sandbox side keeps working if student code replaces json.dumps / json.loads.
_HEADER_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))
"""One encoder for every frame: ``json.dumps`` with options builds a new one per call."""
_json_loads = json.loads


class WireError(ValueError):
    """A frame or value is malformed, too large, or of a type that may not cross."""


@dataclass(frozen=True)
class Opaque:
    """Stands in for a value the sandbox could not send as plain data.

    Attributes:
        type_name: qualified type name of the original value.
        text: a truncated ``repr`` of it, for messages only.
    """

    type_name: str
    text: str

    def __repr__(self) -> str:
        return f"<{self.type_name} object: {self.text}>"


@dataclass(frozen=True)
class Ref:
    """A reference to an object kept on the sandbox side (a handle)."""

    name: str


# --------------------------------------------------------------------- encoding


def _float_tag(x: float) -> Any:
    if math.isfinite(x):
        return x
    return {"__t": "float", "v": "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")}


def _float_from_tag(v: object) -> float:
    if not isinstance(v, str) or v not in ("nan", "inf", "-inf"):
        raise WireError(f"bad float tag {v!r}")
    return float(v)


class _Encoder:
    def __init__(self) -> None:
        self.buffers: list[bytes] = []
        self.total = 0

    def _add_buffer(self, data: bytes) -> int:
        self.total += len(data)
        if self.total > MAX_BUFFER_BYTES:
            raise WireError("value too large to send")
        self.buffers.append(data)
        return len(self.buffers) - 1

    def encode(self, value: Any, depth: int = 0) -> Any:
        if depth > MAX_DEPTH:
            raise WireError("value nested too deeply")
        # Exact type checks first: subclasses (a float with a rigged __eq__) take
        # the slow path below and are converted to the plain base value.
        t = type(value)
        if value is None or t is bool or t is str:
            return value
        if t is int:
            return self._int(value)
        if t is float:
            return _float_tag(value)
        if t is list:
            fast = self._flat_list(value)
            return fast if fast is not None else [self.encode(v, depth + 1) for v in value]
        if t is tuple:
            fast = self._flat_list(value)
            return {"__t": "tuple", "items": fast if fast is not None else [self.encode(v, depth + 1) for v in value]}
        if t is dict:
            return {"__t": "dict", "items": [[self.encode(k, depth + 1), self.encode(v, depth + 1)]
                                               for k, v in value.items()]}
        if t is Ref:
            return {"__t": "ref", "name": str(value.name)}
        if t is Opaque:
            return {"__t": "opaque", "type": value.type_name, "text": value.text}
        np = _np or _loaded_numpy()
        if np is not None:
            if isinstance(value, np.ndarray):
                return self._array(value)
            if isinstance(value, np.generic):
                return self._np_scalar(value)
        if isinstance(value, Fraction):
            return {"__t": "fraction", "n": self._int(int(value.numerator)), "d": self._int(int(value.denominator))}
        if isinstance(value, (bytes, bytearray, memoryview)):
            return {"__t": "bytes", "buf": self._add_buffer(bytes(value))}
        if isinstance(value, bool):
            return bool(value)
        if isinstance(value, int):
            return self._int(int.__index__(value))
        if isinstance(value, float):
            return _float_tag(float.__float__(value))
        if isinstance(value, str):
            return str.__str__(value)
        if isinstance(value, (set, frozenset)):
            return {"__t": "set", "items": [self.encode(v, depth + 1) for v in value]}
        if isinstance(value, dict):
            # defaultdict, OrderedDict, Counter (Q-tables, visit counts) arrive as plain
            # dicts; dict.items bypasses an overridden items().
            return {"__t": "dict", "items": [[self.encode(k, depth + 1), self.encode(v, depth + 1)]
                                               for k, v in dict.items(value)]}
        tensor = _torch_to_numpy(value)
        if tensor is not None:
            return self._array(tensor, origin="torch")
        if isinstance(value, (list, tuple)):
            return self.encode(list(value) if isinstance(value, list) else tuple(value), depth)
        if isinstance(value, range):
            return self.encode(list(value), depth)
        return {"__t": "opaque", "type": _type_name(value), "text": _safe_repr(value)}

    def _flat_list(self, value: list[Any] | tuple[Any, ...]) -> Any:
        """Lists of plain numbers, or of numpy scalars of one dtype, in one piece instead of item by item.

        The grader's training loops send and receive such lists at every step (states, actions, rewards);
        item by item they cost microseconds each. Returns ``None`` when the list is anything else.
        """
        if not value:
            return None
        first = type(value[0])
        if first is int or first is float:
            if not all(type(x) is first for x in value):
                return None
            if first is float:
                return list(value) if all(map(math.isfinite, value)) else None
            return list(value) if max(map(abs, value)).bit_length() <= _MAX_INT_BITS else None
        np = _np or _loaded_numpy()
        if (np is not None and issubclass(first, np.generic) and len(value) > 1
                and all(type(x) is first for x in value)):
            arr = np.asarray(value)
            if arr.dtype.kind in "biuf" and arr.dtype.isnative and arr.dtype.str in ALLOWED_DTYPES \
                    and arr.shape == (len(value),):
                return {"__t": "nplist", "dtype": arr.dtype.str, "buf": self._add_buffer(arr.tobytes())}
        return None

    def _int(self, value: int) -> Any:
        if value.bit_length() > _MAX_INT_BITS:
            raise WireError("integer too large to send")
        return value

    def _array(self, arr: np.ndarray, origin: str | None = None) -> Any:
        if arr.dtype.str not in ALLOWED_DTYPES and arr.dtype.kind in "biufc" and not arr.dtype.isnative:
            arr = arr.astype(arr.dtype.newbyteorder("="))  # big-endian data (np.frombuffer(..., ">f8"))
        if arr.dtype.str not in ALLOWED_DTYPES:
            # Strings, dates, records and objects: described, never pickled.
            return {"__t": "opaque", "type": f"numpy.ndarray[{arr.dtype}]", "text": _safe_repr(arr)}
        data = _numpy().ascontiguousarray(arr).tobytes()
        tag: dict[str, Any] = {"__t": "ndarray", "dtype": arr.dtype.str, "shape": list(arr.shape),
                               "buf": self._add_buffer(data)}
        if origin:
            tag["origin"] = origin
        return tag

    def _np_scalar(self, value: np.generic) -> Any:
        if isinstance(value, str):  # np.str_
            return str.__str__(value)
        if isinstance(value, bytes):  # np.bytes_
            return {"__t": "bytes", "buf": self._add_buffer(bytes.__bytes__(value))}
        arr = _numpy().asarray(value)
        if arr.dtype.kind in "biufc" and not arr.dtype.isnative:
            arr = arr.astype(arr.dtype.newbyteorder("="))
        if arr.dtype.str not in ALLOWED_DTYPES:
            return {"__t": "opaque", "type": _type_name(value), "text": _safe_repr(value)}
        if arr.dtype.kind in "biu":
            return {"__t": "npscalar", "dtype": arr.dtype.str, "v": int(arr)}  # inline: no buffer for one number
        if arr.dtype.kind == "f" and arr.dtype.itemsize <= 8:
            return {"__t": "npscalar", "dtype": arr.dtype.str, "v": _float_tag(float(arr))}  # widening is exact
        return {"__t": "npscalar", "dtype": arr.dtype.str, "buf": self._add_buffer(arr.tobytes())}


def _torch_to_numpy(value: Any) -> np.ndarray | None:
    """Convert a torch tensor to numpy without importing torch when it is absent."""
    mod = type(value).__module__
    if not mod.startswith("torch"):
        return None
    try:
        import torch  # noqa: PLC0415 - only when a tensor is actually sent
    except ImportError:  # pragma: no cover
        return None
    if not isinstance(value, torch.Tensor):
        return None
    try:
        tensor = value.detach().cpu()
        if tensor.dtype == torch.bfloat16:  # numpy has no bfloat16; float32 holds every value exactly
            tensor = tensor.float()
        return tensor.resolve_conj().resolve_neg().numpy()
    except (TypeError, RuntimeError, ValueError):  # sparse, quantized, meta tensors...
        return None


def _type_name(value: Any) -> str:
    t = type(value)
    return f"{t.__module__}.{t.__qualname__}" if t.__module__ != "builtins" else t.__qualname__


def _safe_repr(value: Any) -> str:
    try:
        text = repr(value)
    except Exception as exc:
        text = f"<repr failed: {type(exc).__name__}>"
    if not isinstance(text, str):
        text = "<repr returned a non-string>"
    return text[:OPAQUE_REPR_CHARS]


def encode_frame(message: dict[str, Any]) -> bytes:
    """Encode one message (a dict of values) as a frame.

    >>> decode_frame_bytes(encode_frame({"x": (1, 2.5)}))
    {'x': (1, 2.5)}
    """
    enc = _Encoder()
    body = {str(k): enc.encode(v) for k, v in message.items()}
    header = _HEADER_ENCODER.encode({"body": body, "buffers": [len(b) for b in enc.buffers]}).encode()
    if len(header) > MAX_HEADER_BYTES:
        raise WireError("message too large to send")
    return b"".join([_HEADER_LEN.pack(len(header)), header, *enc.buffers])


# --------------------------------------------------------------------- decoding


class _Decoder:
    def __init__(self, buffers: list[bytes]) -> None:
        self.buffers = buffers
        self.used: set[int] = set()

    def _buf(self, idx: Any) -> bytes:
        if type(idx) is not int or not 0 <= idx < len(self.buffers):
            raise WireError("bad buffer index")
        # The encoder writes each buffer once; a header naming one buffer many
        # times would make the grader copy it many times (a memory bomb).
        if idx in self.used:
            raise WireError("buffer used twice")
        self.used.add(idx)
        return self.buffers[idx]

    def decode(self, value: Any, depth: int = 0) -> Any:
        if depth > MAX_DEPTH:
            raise WireError("value nested too deeply")
        t = type(value)
        if t is int:
            return _checked_int(value)
        if value is None or t in (bool, float, str):
            return value
        if t is list:
            if all(type(v) in _PLAIN for v in value):
                return [_checked_int(v) if type(v) is int else v for v in value]
            return [self.decode(v, depth + 1) for v in value]
        if t is not dict:
            raise WireError(f"unexpected JSON value of type {t.__name__}")
        tag = value.get("__t")
        if tag == "tuple":
            return tuple(self.decode(v, depth + 1) for v in _list(value, "items"))
        if tag == "set":
            items = [self.decode(v, depth + 1) for v in _list(value, "items")]
            try:
                return set(items)
            except TypeError as exc:
                raise WireError("set of unhashable values") from exc
        if tag == "dict":
            out = {}
            for pair in _list(value, "items"):
                if type(pair) is not list or len(pair) != 2:
                    raise WireError("bad dict item")
                key = self.decode(pair[0], depth + 1)
                item = self.decode(pair[1], depth + 1)
                try:
                    out[key] = item
                except TypeError as exc:
                    raise WireError("unhashable dict key") from exc
            return out
        if tag == "float":
            return _float_from_tag(value.get("v"))
        if tag == "fraction":
            n, d = value.get("n"), value.get("d")
            if type(n) is not int or type(d) is not int or d == 0:
                raise WireError("bad fraction")
            return Fraction(_checked_int(n), _checked_int(d))
        if tag == "bytes":
            return self._buf(value.get("buf"))
        if tag == "ndarray":
            return self._array(value)
        if tag == "npscalar":
            dtype = _dtype(value.get("dtype"))
            if "v" in value:
                v = value["v"]
                v = _float_from_tag(v.get("v")) if type(v) is dict and v.get("__t") == "float" else v
                if type(v) not in ((int,) if dtype.kind in "biu" else (int, float)):
                    raise WireError("bad numpy scalar")
                try:
                    with _numpy().errstate(over="raise"):
                        scalar = dtype.type(_checked_int(v) if type(v) is int else v)
                except (OverflowError, FloatingPointError, ValueError):
                    raise WireError("numpy scalar out of range") from None
                if dtype.kind in "biu" and int(scalar) != v:
                    raise WireError("numpy scalar out of range")
                return scalar
            data = self._buf(value.get("buf"))
            if len(data) != dtype.itemsize:
                raise WireError("bad numpy scalar")
            return _numpy().frombuffer(data, dtype=dtype)[0].copy()
        if tag == "nplist":
            dtype = _dtype(value.get("dtype"))
            data = self._buf(value.get("buf"))
            if len(data) % dtype.itemsize:
                raise WireError("bad numpy list")
            return list(_numpy().frombuffer(data, dtype=dtype).copy())
        if tag == "ref":
            name = value.get("name")
            if type(name) is not str:
                raise WireError("bad ref")
            return Ref(name)
        if tag == "opaque":
            tn, text = value.get("type"), value.get("text")
            if type(tn) is not str or type(text) is not str:
                raise WireError("bad opaque value")
            return Opaque(tn[:200], text[:OPAQUE_REPR_CHARS])
        raise WireError(f"unknown tag {tag!r}")

    def _array(self, value: dict[str, Any]) -> np.ndarray:
        dtype = _dtype(value.get("dtype"))
        shape = value.get("shape")
        if (type(shape) is not list or len(shape) > 32
                or not all(type(s) is int and 0 <= s <= MAX_BUFFER_BYTES for s in shape)):
            raise WireError("bad array shape")
        data = self._buf(value.get("buf"))
        count = math.prod(shape)
        if count * dtype.itemsize != len(data):
            raise WireError("array shape does not match its data")
        try:
            return _numpy().frombuffer(data, dtype=dtype).reshape(shape).copy()
        except ValueError as exc:  # e.g. a zero-size array whose other dimensions overflow
            raise WireError(f"bad array shape: {exc}") from None


_PLAIN = frozenset({int, float, str, bool, type(None)})
"""JSON values that decode as themselves."""


def _checked_int(value: int) -> int:
    if value.bit_length() > _MAX_INT_BITS:
        raise WireError("integer too large")
    return value


def _list(value: dict[str, Any], key: str) -> list[Any]:
    items = value.get(key)
    if type(items) is not list:
        raise WireError(f"bad {key}")
    return items


def _dtype(code: Any) -> np.dtype:
    if type(code) is not str or code not in ALLOWED_DTYPES:
        raise WireError(f"dtype {code!r} may not cross the boundary")
    return _numpy().dtype(code)


def decode_parts(header: bytes, buffers: list[bytes]) -> dict[str, Any]:
    """Decode a frame already split into its header and buffers."""
    try:
        parsed = _json_loads(header.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise WireError(f"header is not valid JSON: {exc}") from None
    except ValueError as exc:  # int too long and similar
        raise WireError(f"header rejected: {exc}") from None
    if type(parsed) is not dict or type(parsed.get("body")) is not dict:
        raise WireError("header has no body")
    dec = _Decoder(buffers)
    try:
        return {str(k): dec.decode(v) for k, v in parsed["body"].items()}
    except WireError:
        raise
    except RecursionError:
        raise WireError("value nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as exc:  # the last guard: only WireError leaves
        raise WireError(f"malformed value ({type(exc).__name__}: {exc})") from None


def buffer_lengths(header: bytes) -> list[int]:
    """Read the buffer lengths a header announces, validating their total."""
    try:
        parsed = _json_loads(header.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise WireError("header is not valid JSON") from None
    lens = parsed.get("buffers") if type(parsed) is dict else None
    if type(lens) is not list or not all(type(n) is int and n >= 0 for n in lens):
        raise WireError("header has no valid buffer list")
    if sum(lens) > MAX_BUFFER_BYTES:
        raise WireError("frame announces more data than allowed")
    return lens


def decode_frame_bytes(data: bytes) -> dict[str, Any]:
    """Decode a complete frame held in memory (used by tests and in-process checks)."""
    if len(data) < _HEADER_LEN.size:
        raise WireError("truncated frame")
    (hlen,) = _HEADER_LEN.unpack_from(data)
    if hlen > MAX_HEADER_BYTES or _HEADER_LEN.size + hlen > len(data):
        raise WireError("truncated or oversized header")
    header = data[_HEADER_LEN.size:_HEADER_LEN.size + hlen]
    pos = _HEADER_LEN.size + hlen
    buffers = []
    for n in buffer_lengths(header):
        if pos + n > len(data):
            raise WireError("truncated frame")
        buffers.append(data[pos:pos + n])
        pos += n
    if pos != len(data):
        raise WireError("trailing bytes after frame")
    return decode_parts(header, buffers)


def read_exactly(stream: BinaryIO, n: int) -> bytes:
    """Read exactly ``n`` bytes from a blocking binary stream or raise EOFError."""
    chunks = []
    remaining = n
    while remaining:
        chunk = stream.read(remaining)
        if not chunk:
            raise EOFError("stream closed")
        chunks.append(chunk)
        remaining -= len(chunk)
    return b"".join(chunks)


def read_frame(stream: BinaryIO) -> dict[str, Any]:
    """Read and decode one frame from a blocking stream (sandbox side)."""
    (hlen,) = _HEADER_LEN.unpack(read_exactly(stream, _HEADER_LEN.size))
    if hlen > MAX_HEADER_BYTES:
        raise WireError("oversized header")
    header = read_exactly(stream, hlen)
    buffers = [read_exactly(stream, n) for n in buffer_lengths(header)]
    return decode_parts(header, buffers)


HEADER_STRUCT = _HEADER_LEN
