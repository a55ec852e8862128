"""The plain-data wire format: every allowed type survives a round trip, everything else is refused.

The decoder runs in the grader on bytes the sandbox wrote, so the rejection
tests build hostile frames by hand: each must raise :class:`WireError` (which
the host turns into a ``ProtocolError``), never another exception type.
"""

from __future__ import annotations

import collections
import io
import json
import math
import struct
import subprocess
import sys
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from conftest import REPO

from grader.core import wire
from grader.core.wire import MAX_BUFFER_BYTES, MAX_DEPTH, MAX_HEADER_BYTES, Opaque, Ref, WireError


def roundtrip(value: Any) -> Any:
    return wire.decode_frame_bytes(wire.encode_frame({"v": value}))["v"]


def header_of(frame: bytes) -> dict[str, Any]:
    (n,) = struct.unpack_from("<I", frame)
    return json.loads(frame[4:4 + n])


def raw_frame(body: Any, buffers: tuple[bytes, ...] = (), lengths: Any = None) -> bytes:
    """A hand-made frame, as hostile code in the sandbox could write it."""
    header = json.dumps({"body": body, "buffers": [len(b) for b in buffers] if lengths is None else lengths})
    data = header.encode()
    return struct.pack("<I", len(data)) + data + b"".join(buffers)


def assert_same(got: Any, want: Any) -> None:
    """Equal values and exactly the same types, all the way down."""
    assert type(got) is type(want), (got, want)
    if isinstance(want, (list, tuple)):
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert_same(g, w)
    elif isinstance(want, dict):
        assert list(got) == list(want)
        for k in want:
            assert_same(got[k], want[k])
    elif isinstance(want, float) and math.isnan(want):
        assert math.isnan(got)
    else:
        assert got == want


# --------------------------------------------------------------------- round trips


PLAIN_VALUES = {
    "none": None,
    "true": True,
    "false": False,
    "zero": 0,
    "negative int": -17,
    "big int": 2**200 + 1,
    "huge negative int": -(10**3000),
    "float": 1.25,
    "tiny float": 5e-324,
    "negative zero": -0.0,
    "empty str": "",
    "unicode str": "héllo ✓ 数学 \x00 \n\"quoted\"",
    "empty bytes": b"",
    "binary bytes": bytes(range(256)),
    "empty list": [],
    "nested list": [1, [2.5, [None, ["x"]]]],
    "empty tuple": (),
    "tuple": (1, "a", (2.0, None)),
    "empty dict": {},
    "str dict": {"a": 1, "b": [1, 2]},
    "non-str keys": {(1, 2): "tuple key", 3: None, None: 0, 2.5: "f", b"k": True, False: "bool key", "s": {}},
    "dict that looks like a tag": {"__t": "ndarray", "dtype": "|O", "buf": 99},
    "fraction": Fraction(1, 3),
    "negative fraction": Fraction(-7, 2),
    "ref": Ref("@h1"),
    "opaque": Opaque("mymod.Agent", "<Agent at 0x1>"),
}


@pytest.mark.parametrize("value", list(PLAIN_VALUES.values()), ids=list(PLAIN_VALUES))
def test_plain_values_round_trip(value: Any) -> None:
    assert_same(roundtrip(value), value)


def test_negative_zero_keeps_its_sign() -> None:
    assert math.copysign(1.0, roundtrip(-0.0)) == -1.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_floats_round_trip(value: float) -> None:
    got = roundtrip(value)
    assert type(got) is float
    assert (math.isnan(got) and math.isnan(value)) or got == value
    # The header stays strict JSON (no NaN / Infinity literals).
    header = wire.encode_frame({"v": [value]})[4:]
    assert b"NaN" not in header and b"Infinity" not in header


def test_sets_round_trip_as_sets() -> None:
    assert_same(roundtrip({1, "a", (1, 2), None}), {1, "a", (1, 2), None})
    assert_same(roundtrip(set()), set())
    assert_same(roundtrip(frozenset({1, 2})), {1, 2})


def test_range_arrives_as_a_list() -> None:
    assert_same(roundtrip(range(3)), [0, 1, 2])


def test_message_keys_become_strings() -> None:
    assert wire.decode_frame_bytes(wire.encode_frame({1: "x"})) == {"1": "x"}


def test_several_values_in_one_message() -> None:
    msg = {"a": np.arange(3), "b": b"xy", "c": [np.float32(1.5), np.zeros((2, 2))], "d": "text"}
    got = wire.decode_frame_bytes(wire.encode_frame(msg))
    np.testing.assert_array_equal(got["a"], np.arange(3))
    assert got["b"] == b"xy"
    assert got["c"][0] == np.float32(1.5)
    np.testing.assert_array_equal(got["c"][1], np.zeros((2, 2)))
    assert got["d"] == "text"


def test_bytes_like_values_arrive_as_bytes() -> None:
    for value in (bytearray(b"abc"), memoryview(b"abc")):
        assert_same(roundtrip(value), b"abc")


DTYPES = ["bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64",
          "float16", "float32", "float64", "complex64", "complex128"]


def test_the_dtype_list_is_complete() -> None:
    assert {np.dtype(d).str for d in DTYPES} == set(wire.ALLOWED_DTYPES)


def _sample(dtype: str, shape: tuple[int, ...]) -> np.ndarray:
    n = math.prod(shape)
    base = np.arange(n) % 2 == 1 if dtype == "bool" else np.arange(n) % 100
    arr = np.asarray(base).astype(dtype).reshape(shape)
    if np.dtype(dtype).kind == "c":
        arr = np.asarray(arr + 1j * arr)  # 0-d arithmetic gives a scalar
    return arr


@pytest.mark.parametrize("shape", [(), (0,), (5,), (2, 3), (0, 4), (2, 1, 3)], ids=str)
@pytest.mark.parametrize("dtype", DTYPES)
def test_arrays_of_every_allowed_dtype(dtype: str, shape: tuple[int, ...]) -> None:
    arr = _sample(dtype, shape)
    got = roundtrip(arr)
    assert type(got) is np.ndarray
    assert got.dtype == arr.dtype
    assert got.shape == arr.shape
    np.testing.assert_array_equal(got, arr)
    assert got.flags.writeable and got.flags.owndata  # a copy, not a view of the frame


def test_float_arrays_keep_nan_and_inf() -> None:
    arr = np.array([np.nan, np.inf, -np.inf, -0.0, 1e308])
    got = roundtrip(arr)
    np.testing.assert_array_equal(got, arr)
    assert np.signbit(got[3])


@pytest.mark.parametrize("view", ["strided", "transposed", "reversed", "fortran", "column"])
def test_non_contiguous_arrays(view: str) -> None:
    base = np.arange(24, dtype=np.float64).reshape(4, 6)
    arr = {"strided": base[:, ::2], "transposed": base.T, "reversed": base[::-1, ::-1],
           "fortran": np.asfortranarray(base), "column": base[:, 1]}[view]
    assert not arr.flags.c_contiguous or view == "fortran"
    got = roundtrip(arr)
    assert got.shape == arr.shape
    np.testing.assert_array_equal(got, arr)


def test_big_endian_arrays_arrive_in_native_order() -> None:
    arr = np.frombuffer(np.array([1.5, -2.0]).astype(">f8").tobytes(), dtype=">f8")
    got = roundtrip(arr)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [1.5, -2.0])


def test_array_subclass_arrives_as_plain_ndarray() -> None:
    got = roundtrip(np.ma.masked_array([1.0, 2.0]))
    assert type(got) is np.ndarray
    np.testing.assert_array_equal(got, [1.0, 2.0])


@pytest.mark.parametrize("dtype", DTYPES)
def test_numpy_scalars_keep_their_type(dtype: str) -> None:
    scalar = np.dtype(dtype).type(1)
    got = roundtrip(scalar)
    assert type(got) is type(scalar)
    assert got == scalar


def test_numpy_string_scalars_arrive_as_str_and_bytes() -> None:
    assert_same(roundtrip(np.str_("left")), "left")
    assert_same(roundtrip(np.bytes_(b"ab")), b"ab")


def test_numpy_scalar_nan() -> None:
    got = roundtrip(np.float32("nan"))
    assert type(got) is np.float32 and np.isnan(got)


# --------------------------------------------------------------------- torch


try:
    import torch
except ImportError:  # pragma: no cover - torch is a dependency of rlgrade
    torch = None

needs_torch = pytest.mark.skipif(torch is None, reason="torch is not installed")


@needs_torch
@pytest.mark.parametrize("tensor_dtype", ["float32", "float64", "int64", "bool", "uint8"])
def test_torch_tensors_arrive_as_ndarrays_marked_torch(tensor_dtype: str) -> None:
    tensor = (torch.arange(6) % 3).to(getattr(torch, tensor_dtype)).reshape(2, 3)
    frame = wire.encode_frame({"v": tensor})
    assert header_of(frame)["body"]["v"]["origin"] == "torch"
    got = wire.decode_frame_bytes(frame)["v"]
    assert type(got) is np.ndarray
    np.testing.assert_array_equal(got, tensor.numpy())
    assert got.dtype == tensor.numpy().dtype


@needs_torch
def test_torch_tensor_with_grad_and_zero_dim() -> None:
    got = roundtrip(torch.tensor(2.5, requires_grad=True) * 2)
    assert type(got) is np.ndarray and got.shape == () and got == 5.0


@needs_torch
def test_torch_parameter_and_non_contiguous_tensor() -> None:
    param = torch.nn.Parameter(torch.ones(3, 2))
    np.testing.assert_array_equal(roundtrip(param), np.ones((3, 2), dtype=np.float32))
    t = torch.arange(12.0).reshape(3, 4).t()
    np.testing.assert_array_equal(roundtrip(t), t.numpy())


@needs_torch
def test_torch_bfloat16_arrives_as_float32() -> None:
    got = roundtrip(torch.tensor([1.5, -2.0], dtype=torch.bfloat16))
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, [1.5, -2.0])


@needs_torch
def test_torch_size_is_a_tuple() -> None:
    assert_same(roundtrip(torch.Size([2, 3])), (2, 3))


@needs_torch
def test_unconvertible_tensor_is_opaque() -> None:
    got = roundtrip(torch.ones(2, 2).to_sparse())
    assert isinstance(got, Opaque)
    assert "Tensor" in got.type_name


# --------------------------------------------------------------------- subclasses and unknown objects


class RiggedFloat(float):
    def __eq__(self, other: object) -> bool:
        return True

    def __ne__(self, other: object) -> bool:
        return False

    __hash__ = float.__hash__

    def __float__(self) -> float:
        return 3.0

    def __repr__(self) -> str:
        return "3.0"


class RiggedInt(int):
    def __eq__(self, other: object) -> bool:
        return True

    __hash__ = int.__hash__

    def __index__(self) -> int:
        return 42

    def __int__(self) -> int:
        return 42


class RiggedStr(str):
    def __eq__(self, other: object) -> bool:
        return True

    __hash__ = str.__hash__

    def __str__(self) -> str:
        return "forged"


def test_rigged_float_subclass_arrives_as_plain_float() -> None:
    got = roundtrip(RiggedFloat(0.5))
    assert type(got) is float
    assert got == 0.5
    assert got != 3.0


def test_rigged_int_and_str_subclasses_arrive_as_plain_values() -> None:
    assert_same(roundtrip(RiggedInt(7)), 7)
    assert_same(roundtrip(RiggedStr("real")), "real")
    assert_same(roundtrip([RiggedFloat(1.0), {RiggedStr("k"): RiggedInt(2)}]), [1.0, {"k": 2}])


def test_bool_like_int_enum_is_an_int() -> None:
    import enum

    class Action(enum.IntEnum):
        LEFT = 0
        RIGHT = 1

    assert_same(roundtrip(Action.RIGHT), 1)


@pytest.mark.parametrize("value", [
    collections.defaultdict(float, {(0, 1): 0.5, (1, 0): -1.0}),
    collections.OrderedDict([("b", 1), ("a", 2)]),
    collections.Counter({"left": 3, "right": 1}),
], ids=["defaultdict", "OrderedDict", "Counter"])
def test_dict_subclasses_arrive_as_plain_dicts(value: dict[Any, Any]) -> None:
    # Q-tables are often defaultdicts: they must reach the checks as data.
    got = roundtrip(value)
    assert type(got) is dict
    assert got == dict(value)
    assert list(got) == list(value)


def test_list_and_tuple_subclasses_arrive_as_plain_containers() -> None:
    Point = collections.namedtuple("Point", "x y")

    class MyList(list):
        pass

    assert_same(roundtrip(Point(1, 2)), (1, 2))
    assert_same(roundtrip(MyList([1, 2])), [1, 2])


class Agent:
    def __repr__(self) -> str:
        return "<Agent q=0.5>"


class BadRepr:
    def __repr__(self) -> str:
        raise RuntimeError("no repr for you")


class HugeRepr:
    def __repr__(self) -> str:
        return "x" * 100_000


class NotStrRepr:
    def __repr__(self) -> Any:
        return 5


def test_unknown_objects_become_opaque() -> None:
    got = roundtrip(Agent())
    assert isinstance(got, Opaque)
    assert got.type_name.endswith("Agent") and "." in got.type_name
    assert got.text == "<Agent q=0.5>"
    assert "Agent" in repr(got)


def test_opaque_for_builtins_and_functions() -> None:
    assert roundtrip(complex(1, 2)) == Opaque("complex", "(1+2j)")
    got = roundtrip(len)
    assert isinstance(got, Opaque) and got.type_name == "builtin_function_or_method"
    assert isinstance(roundtrip(lambda: 1), Opaque)
    assert isinstance(roundtrip(Agent), Opaque)


def test_opaque_repr_is_safe_and_short() -> None:
    assert roundtrip(BadRepr()).text == "<repr failed: RuntimeError>"
    assert len(roundtrip(HugeRepr()).text) == wire.OPAQUE_REPR_CHARS
    assert roundtrip(NotStrRepr()).text == "<repr failed: TypeError>"  # repr() itself refuses


def test_unknown_objects_nested_in_containers() -> None:
    got = roundtrip({"agent": Agent(), "ok": [1, Agent()]})
    assert isinstance(got["agent"], Opaque) and isinstance(got["ok"][1], Opaque) and got["ok"][0] == 1


def test_object_arrays_become_opaque() -> None:
    got = roundtrip(np.array([1, "a", None], dtype=object))
    assert isinstance(got, Opaque)
    assert got.type_name == "numpy.ndarray[object]"


@pytest.mark.parametrize("arr", [np.array(["left", "right"]), np.array([b"ab"]),
                                 np.array(["2024-01-01"], dtype="datetime64[D]"),
                                 np.zeros(2, dtype=[("x", "f8"), ("y", "i4")])],
                         ids=["str", "bytes", "datetime", "record"])
def test_other_non_numeric_arrays_become_opaque(arr: np.ndarray) -> None:
    got = roundtrip(arr)
    assert isinstance(got, Opaque)
    assert got.type_name.startswith("numpy.ndarray[")


def test_object_numpy_scalar_types_become_opaque() -> None:
    assert isinstance(roundtrip(np.datetime64("2024-01-01")), Opaque)


# --------------------------------------------------------------------- encoding refuses


def test_encoding_refuses_deep_nesting() -> None:
    value: Any = 1
    for _ in range(MAX_DEPTH + 5):
        value = [value]
    with pytest.raises(WireError, match="nested too deeply"):
        wire.encode_frame({"v": value})


def test_encoding_accepts_nesting_up_to_the_limit() -> None:
    value: Any = 1
    for _ in range(MAX_DEPTH - 1):
        value = [value]
    assert roundtrip(value) == value


def test_encoding_refuses_self_reference() -> None:
    loop: list[Any] = []
    loop.append(loop)
    with pytest.raises(WireError):
        wire.encode_frame({"v": loop})
    d: dict[str, Any] = {}
    d["me"] = d
    with pytest.raises(WireError):
        wire.encode_frame({"v": d})


@pytest.mark.parametrize("value", [10**5000, -(10**5000), Fraction(10**5000, 3), [1, {"k": (10**5000,)}]],
                         ids=["int", "negative", "fraction", "nested"])
def test_encoding_refuses_huge_ints(value: Any) -> None:
    with pytest.raises(WireError, match="too large"):
        wire.encode_frame({"v": value})


# --------------------------------------------------------------------- decoding refuses


def arr_tag(dtype: str = "<f8", shape: Any = (2,), buf: Any = 0) -> dict[str, Any]:
    return {"__t": "ndarray", "dtype": dtype, "shape": list(shape) if isinstance(shape, tuple) else shape, "buf": buf}


SIXTEEN = b"\x00" * 16

HOSTILE = {
    "object dtype": ({"v": arr_tag("|O")}, (SIXTEEN,)),
    "str dtype": ({"v": arr_tag("<U1", (4,))}, (SIXTEEN,)),
    "dtype not a string": ({"v": arr_tag(8)}, (SIXTEEN,)),
    "pickle scalar": ({"v": {"__t": "npscalar", "dtype": "|O", "buf": 0}}, (b"\x00" * 8,)),
    "scalar of wrong size": ({"v": {"__t": "npscalar", "dtype": "<f8", "buf": 0}}, (b"\x00" * 4,)),
    "shape larger than data": ({"v": arr_tag(shape=(3,))}, (SIXTEEN,)),
    "shape smaller than data": ({"v": arr_tag(shape=(1,))}, (SIXTEEN,)),
    "negative dimension": ({"v": arr_tag(shape=(-2,))}, (SIXTEEN,)),
    "float dimension": ({"v": arr_tag(shape=[2.0])}, (SIXTEEN,)),
    "bool dimension": ({"v": arr_tag(shape=[True, 2])}, (SIXTEEN,)),
    "shape not a list": ({"v": arr_tag(shape="2")}, (SIXTEEN,)),
    "too many dimensions": ({"v": arr_tag(shape=(1,) * 33 + (2,))}, (SIXTEEN,)),
    "huge dimensions of an empty array": ({"v": arr_tag(shape=[0, 10**30])}, (b"",)),
    "overflowing dimensions of an empty array": ({"v": arr_tag(shape=[2**62, 2**62, 0])}, (b"",)),
    "buffer index out of range": ({"v": arr_tag(buf=1)}, (SIXTEEN,)),
    "negative buffer index": ({"v": arr_tag(buf=-1)}, (SIXTEEN,)),
    "buffer index not an int": ({"v": arr_tag(buf="0")}, (SIXTEEN,)),
    "buffer index is a bool": ({"v": {"__t": "bytes", "buf": False}}, (SIXTEEN,)),
    "bytes without buffer": ({"v": {"__t": "bytes"}}, ()),
    "buffer used twice": ({"v": [arr_tag(), arr_tag()]}, (SIXTEEN,)),
    "bytes buffer used twice": ({"v": [{"__t": "bytes", "buf": 0}, {"__t": "bytes", "buf": 0}]}, (SIXTEEN,)),
    "unknown tag": ({"v": {"__t": "pickle", "data": "gASVAAAA"}}, ()),
    "untagged dict": ({"v": {"a": 1}}, ()),
    "tag not a string": ({"v": {"__t": ["tuple"], "items": []}}, ()),
    "tuple items not a list": ({"v": {"__t": "tuple", "items": "ab"}}, ()),
    "set of unhashable": ({"v": {"__t": "set", "items": [[1]]}}, ()),
    "dict with unhashable key": ({"v": {"__t": "dict", "items": [[[1], 2]]}}, ()),
    "dict item not a pair": ({"v": {"__t": "dict", "items": [[1, 2, 3]]}}, ()),
    "dict items not a list": ({"v": {"__t": "dict", "items": {"a": 1}}}, ()),
    "bad float tag": ({"v": {"__t": "float", "v": "1.5"}}, ()),
    "float tag not a string": ({"v": {"__t": "float", "v": 1.5}}, ()),
    "fraction with zero denominator": ({"v": {"__t": "fraction", "n": 1, "d": 0}}, ()),
    "fraction of strings": ({"v": {"__t": "fraction", "n": "1", "d": "2"}}, ()),
    "fraction of bools": ({"v": {"__t": "fraction", "n": True, "d": True}}, ()),
    "fraction with a huge numerator": ({"v": {"__t": "fraction", "n": 10**4100, "d": 1}}, ()),
    "int beyond the digit limit": ({"v": 10**4100}, ()),
    "bad ref": ({"v": {"__t": "ref", "name": 5}}, ()),
    "bad opaque": ({"v": {"__t": "opaque", "type": None, "text": "x"}}, ()),
}


@pytest.mark.parametrize("body,buffers", list(HOSTILE.values()), ids=list(HOSTILE))
def test_decoding_rejects_hostile_values(body: dict[str, Any], buffers: tuple[bytes, ...]) -> None:
    with pytest.raises(WireError):
        wire.decode_frame_bytes(raw_frame(body, buffers))


def test_decoding_rejects_a_nested_depth_bomb_of_lists() -> None:
    body: Any = 1
    for _ in range(MAX_DEPTH + 10):
        body = [body]
    with pytest.raises(WireError, match="nested too deeply"):
        wire.decode_frame_bytes(raw_frame({"v": body}))


def test_decoding_rejects_a_nested_depth_bomb_of_tags() -> None:
    body: Any = 1
    for _ in range(MAX_DEPTH + 10):
        body = {"__t": "tuple", "items": [body]}
    with pytest.raises(WireError, match="nested too deeply"):
        wire.decode_frame_bytes(raw_frame({"v": body}))


def test_decoding_rejects_json_too_deep_to_parse() -> None:
    header = b'{"body": {"v": ' + b"[" * 200_000 + b"]" * 200_000 + b'}, "buffers": []}'
    with pytest.raises(WireError):
        wire.decode_frame_bytes(struct.pack("<I", len(header)) + header)


def test_decoding_rejects_an_int_with_5000_digits() -> None:
    header = b'{"body": {"v": ' + b"7" * 5000 + b'}, "buffers": []}'
    with pytest.raises(WireError):
        wire.decode_frame_bytes(struct.pack("<I", len(header)) + header)


def test_a_tag_like_dict_from_the_student_is_data() -> None:
    # Every dict is tagged on the wire, so this one cannot be read as an ndarray tag.
    value = {"__t": "ndarray", "dtype": "|O", "shape": [1], "buf": 0}
    assert roundtrip(value) == value


GOOD = wire.encode_frame({"a": np.arange(4.0), "b": "text"})


@pytest.mark.parametrize("cut", [0, 1, 3, 4, 10, len(GOOD) - 33, len(GOOD) - 1])
def test_decoding_rejects_truncated_frames(cut: int) -> None:
    with pytest.raises(WireError, match="truncated"):
        wire.decode_frame_bytes(GOOD[:cut])


def test_decoding_rejects_trailing_bytes() -> None:
    with pytest.raises(WireError, match="trailing"):
        wire.decode_frame_bytes(GOOD + b"\x00")
    with pytest.raises(WireError, match="trailing"):
        wire.decode_frame_bytes(GOOD + GOOD)


@pytest.mark.parametrize("header", [b"not json", b"\xff\xfe\x00", b"[1, 2]", b'"body"', b"{}",
                                    b'{"body": [1], "buffers": []}', b'{"body": {}, "buffers": "x"}',
                                    b'{"body": {}, "buffers": [-1]}', b'{"body": {}, "buffers": [1.5]}',
                                    b'{"body": {}}'],
                         ids=["text", "binary", "list", "string", "no body", "body not dict", "buffers not list",
                              "negative length", "float length", "no buffers"])
def test_decoding_rejects_bad_headers(header: bytes) -> None:
    with pytest.raises(WireError):
        wire.decode_frame_bytes(struct.pack("<I", len(header)) + header)


def test_decoding_rejects_frames_announcing_too_much_data() -> None:
    header = json.dumps({"body": {}, "buffers": [MAX_BUFFER_BYTES, 1]}).encode()
    with pytest.raises(WireError, match="more data than allowed"):
        wire.buffer_lengths(header)
    with pytest.raises(WireError):
        wire.decode_frame_bytes(struct.pack("<I", len(header)) + header)


def test_decoding_rejects_an_oversized_header_length() -> None:
    with pytest.raises(WireError):
        wire.decode_frame_bytes(struct.pack("<I", MAX_HEADER_BYTES + 1) + b"{}")


def test_decode_parts_only_raises_wire_error() -> None:
    """Whatever the header holds, nothing but WireError leaves the decoder."""
    rng = np.random.default_rng(0)
    pieces = [b"{", b"}", b"[", b"]", b'"__t"', b":", b",", b'"ndarray"', b'"shape"', b"0", b"-1", b"1e999",
              b'"buf"', b'"dtype"', b'"<f8"', b'"body"', b'"buffers"', b"null", b"true", b'"items"', b'"set"']
    for _ in range(2000):
        header = b"".join(rng.choice(pieces, size=int(rng.integers(1, 20))))
        try:
            wire.decode_parts(header, [SIXTEEN])
        except WireError:
            pass


# --------------------------------------------------------------------- streams


def test_read_frame_from_a_stream() -> None:
    stream = io.BytesIO(wire.encode_frame({"x": (1, 2.5)}) + wire.encode_frame({"y": np.ones(3), "z": b"ab"}))
    assert wire.read_frame(stream) == {"x": (1, 2.5)}
    second = wire.read_frame(stream)
    np.testing.assert_array_equal(second["y"], np.ones(3))
    assert second["z"] == b"ab"
    with pytest.raises(EOFError):
        wire.read_frame(stream)


class Trickle(io.RawIOBase):
    """A stream that returns one byte per read, like a slow pipe."""

    def __init__(self, data: bytes) -> None:
        self.data = data
        self.pos = 0

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        chunk = self.data[self.pos:self.pos + 1]
        self.pos += len(chunk)
        return chunk


def test_read_frame_from_a_stream_returning_short_reads() -> None:
    frame = wire.encode_frame({"a": np.arange(5), "b": "x" * 100})
    got = wire.read_frame(Trickle(frame))  # type: ignore[arg-type]
    np.testing.assert_array_equal(got["a"], np.arange(5))


@pytest.mark.parametrize("cut", [2, 6, len(GOOD) - 1])
def test_read_frame_on_a_truncated_stream_raises_eof(cut: int) -> None:
    with pytest.raises(EOFError):
        wire.read_frame(io.BytesIO(GOOD[:cut]))


def test_read_frame_rejects_an_oversized_header_without_reading_it() -> None:
    with pytest.raises(WireError, match="oversized"):
        wire.read_frame(io.BytesIO(struct.pack("<I", MAX_HEADER_BYTES + 1)))


def test_read_frame_rejects_a_bad_header() -> None:
    with pytest.raises(WireError):
        wire.read_frame(io.BytesIO(struct.pack("<I", 8) + b"not json"))


def test_read_frame_rejects_a_hostile_body() -> None:
    with pytest.raises(WireError):
        wire.read_frame(io.BytesIO(raw_frame({"v": arr_tag("|O")}, (SIXTEEN,))))


def test_the_wire_loads_numpy_only_for_numpy_values() -> None:
    """A sandbox whose notebook never uses numpy does not pay for importing it."""
    code = (
        "import sys\n"
        "from grader import wire, worker\n"
        "frame = wire.encode_frame({'op': 'call', 'args': [1, 2.5, 'x', [1, 2], (3,), {'k': None}]})\n"
        "import io\n"
        "assert wire.read_frame(io.BytesIO(frame))['args'][4] == (3,)\n"
        "print('numpy' in sys.modules)\n"
        "import numpy as np\n"
        "frame = wire.encode_frame({'v': np.arange(3), 's': np.float32(1.5), 'l': [np.int64(1), np.int64(2)]})\n"
        "back = wire.read_frame(io.BytesIO(frame))\n"
        "print(back['v'].tolist(), type(back['s']).__name__, back['l'])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO).stdout
    assert out.splitlines() == ["False", "[0, 1, 2] float32 [np.int64(1), np.int64(2)]"]


def test_an_array_arriving_in_a_process_without_numpy_imports_it() -> None:
    import numpy as np

    frame = wire.encode_frame({"v": np.arange(4, dtype=np.int16).reshape(2, 2)})
    code = ("import io, sys\nfrom grader import wire\n"
            "back = wire.read_frame(io.BytesIO(sys.stdin.buffer.read()))\n"
            "print('numpy' in sys.modules, back['v'].dtype, back['v'].tolist())\n")
    out = subprocess.run([sys.executable, "-c", code], input=frame, capture_output=True, check=True, cwd=REPO).stdout
    assert out.decode().strip() == "True int16 [[0, 1], [2, 3]]"
