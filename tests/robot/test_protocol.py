"""The wire protocol: framing, numpy arrays, errors, addresses."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from dexdash.robot.address import parse_address, websocket_uri
from dexdash.robot.errors import (
    ProtocolError,
    RobotBusyError,
    RobotDriverError,
    RobotEStopped,
)
from dexdash.robot.protocol import decode, encode, error_reply, raise_for_error, require


@pytest.mark.parametrize("dtype", ["?", "u1", "<i4", "<i8", "<f4", "<f8"])
@pytest.mark.parametrize("shape", [(), (0,), (46,), (4, 5, 3)])
def test_arrays_round_trip_exactly(dtype, shape):
    array = (np.arange(int(np.prod(shape))) % 7).astype(dtype).reshape(shape)
    out = decode(encode({"type": "obs", "obs": {"x": array}}))["obs"]["x"]
    assert out.dtype == array.dtype and out.shape == array.shape
    np.testing.assert_array_equal(out, array)
    out[...] = 0  # the receiver owns a writable copy


def test_strided_and_big_endian_arrays_arrive_as_values():
    base = np.arange(24, dtype=">f8").reshape(4, 6)
    view = base[:, ::2]
    out = decode(encode({"type": "step", "action": view}))["action"]
    np.testing.assert_array_equal(out, view)
    assert out.dtype == np.dtype("<f8")


def test_an_array_travels_as_raw_bytes():
    points = np.zeros((1000, 3), dtype=np.float32)
    size = len(encode({"type": "obs", "pointcloud": points}))
    assert points.nbytes <= size < points.nbytes + 64


def test_numpy_scalars_and_tuples_become_plain_values():
    msg = decode(
        encode({"type": "status", "steps": np.int64(3), "hz": np.float32(20), "t": (1, 2)})
    )
    assert msg == {"type": "status", "steps": 3, "hz": 20.0, "t": [1, 2]}


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.array(["a"], dtype=object), "cannot be sent; allowed"),
        (np.array([1 + 2j]), "cannot be sent; allowed"),
        (object(), "values of type object cannot be sent"),
    ],
)
def test_values_outside_the_protocol_are_refused(value, message):
    with pytest.raises(ProtocolError, match=message):
        encode({"type": "x", "v": value})


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("text", "text frames are not part of the protocol"),
        (b"\xc1", "not a msgpack message"),
        (msgpack.packb([1, 2]), "a message is a map with a str 'type'"),
        (msgpack.packb({"kind": "x"}), "a message is a map with a str 'type'"),
        (msgpack.packb({"type": "x", "a": msgpack.ExtType(9, b"")}), "unknown msgpack extension"),
        (
            msgpack.packb({"type": "x", "a": msgpack.ExtType(1, b"\x03<f8\x01\x02\x00\x00\x00")}),
            "needs 16 bytes; got 0",
        ),
    ],
)
def test_malformed_messages_are_protocol_errors(data, message):
    with pytest.raises(ProtocolError, match=message):
        decode(data)


def test_require_names_the_field_and_type():
    msg = {"type": "step", "seq": "3", "flag": True}
    with pytest.raises(ProtocolError, match="'step' message lacks field 'obs_id'"):
        require(msg, "obs_id", int)
    with pytest.raises(ProtocolError, match="'step' field 'seq' must be int; got str"):
        require(msg, "seq", int)
    with pytest.raises(ProtocolError, match="must not be a bool"):
        require(msg, "flag", int)
    assert require(msg, "flag", bool) is True


@pytest.mark.parametrize(
    ("code", "error"),
    [
        ("busy", RobotBusyError),
        ("estopped", RobotEStopped),
        ("driver", RobotDriverError),
        ("version", ProtocolError),
        ("bad_request", ProtocolError),
    ],
)
def test_error_replies_raise_their_exception(code, error):
    with pytest.raises(error, match=rf"robot agent: what happened \[{code}\]"):
        raise_for_error(error_reply(7, code, "what happened"))
    raise_for_error({"type": "obs", "id": 7})  # other replies pass


@pytest.mark.parametrize(
    ("address", "expected", "uri"),
    [
        ("127.0.0.1:8765", ("127.0.0.1", 8765), "ws://127.0.0.1:8765"),
        (" robot.lab:9000 ", ("robot.lab", 9000), "ws://robot.lab:9000"),
        ("[::1]:8765", ("::1", 8765), "ws://[::1]:8765"),
    ],
)
def test_addresses_parse(address, expected, uri):
    assert parse_address(address) == expected
    assert websocket_uri(address) == uri


@pytest.mark.parametrize("address", ["127.0.0.1", ":8765", "host:0", "host:70000", "host:x", 8765])
def test_bad_addresses_say_the_form(address):
    with pytest.raises(ValueError, match="a robot address is HOST:PORT"):
        parse_address(address)
