"""RTDE's codecs and the simulated controller's answers, as UR's RTDE guide (protocol 2)
defines them, from a plain socket client (tests/test_arm_contract.py drives it with ur_rtde)."""

import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcelfd.devices import rtde
from forcelfd.errors import ProtocolError

_VALUES = {"BOOL": st.booleans(), "UINT8": st.integers(0, 255), "UINT32": st.integers(0, 2**32 - 1),
           "UINT64": st.integers(0, 2**64 - 1), "INT32": st.integers(-2**31, 2**31 - 1),
           "DOUBLE": st.floats(allow_nan=False), "VECTOR3D": st.lists(st.floats(allow_nan=False), min_size=3, max_size=3),
           "VECTOR6D": st.lists(st.floats(allow_nan=False), min_size=6, max_size=6),
           "VECTOR6INT32": st.lists(st.integers(-2**31, 2**31 - 1), min_size=6, max_size=6),
           "VECTOR6UINT32": st.lists(st.integers(0, 2**32 - 1), min_size=6, max_size=6)}
_SIZES = {"BOOL": 1, "UINT8": 1, "UINT32": 4, "UINT64": 8, "INT32": 4, "DOUBLE": 8, "VECTOR3D": 24, "VECTOR6D": 48,
          "VECTOR6INT32": 24, "VECTOR6UINT32": 24}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(sorted(_VALUES)), min_size=1, max_size=8).flatmap(
    lambda types: st.tuples(st.just(types), st.tuples(*[_VALUES[t] for t in types]))))
def test_fields_round_trip_big_endian(case):
    types, values = case
    data = rtde.pack_fields(types, list(values))
    assert len(data) == sum(_SIZES[t] for t in types)  # the guide's sizes, no padding
    assert rtde.unpack_fields(types, data) == [list(v) if isinstance(v, list) else v for v in values]


def test_header_and_known_layouts():
    pkg = rtde.encode_package(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2))
    assert pkg == b"\x00\x05V\x00\x02"  # size 5 including the header, 'V', version 2
    assert rtde.decode_header(pkg) == (5, 86)
    assert rtde.pack_fields(["INT32", "DOUBLE"], [-2, 1.0]) == b"\xff\xff\xff\xfe" + struct.pack(">d", 1.0)
    with pytest.raises(ProtocolError):
        rtde.decode_header(b"\x00")
    with pytest.raises(ProtocolError):
        rtde.decode_header(b"\x00\x02V")  # smaller than its own header
    with pytest.raises(ProtocolError):
        rtde.recipe_struct(["NOT_FOUND"])


def _client(host):
    s = socket.create_connection((host, rtde.RTDE_PORT), timeout=5)
    buf = b""

    def ask(ptype, payload=b""):
        nonlocal buf
        if ptype is not None:
            s.sendall(rtde.encode_package(ptype, payload))
        while len(buf) < 3 or len(buf) < rtde.decode_header(buf)[0]:
            buf += s.recv(4096)
        size, got = rtde.decode_header(buf)
        body, buf = buf[3:size], buf[size:]
        return got, body

    return s, ask


def test_simulated_controller_answers_as_the_guide_says():
    host = "127.0.3.7"
    with rtde.SimURController(host, q0=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], wrench_tcp=[1, 2, 3, 4, 5, 6],
                              version=(5, 11, 1, 108318)):  # an e-series: 500 Hz
        a, ask = _client(host)
        b, ask_b = _client(host)
        try:
            assert ask(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == (86, b"\x01")
            assert ask(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 9)) == (86, b"\x00")  # refused
            assert ask(rtde.GET_URCONTROL_VERSION) == (118, struct.pack(">IIII", 5, 11, 1, 108318))
            freq = struct.pack(">d", 125.0)
            too_fast = struct.pack(">d", 1000.0)
            assert ask(rtde.SETUP_OUTPUTS, too_fast + b"actual_q") == (79, b"\x00VECTOR6D")  # above 500 Hz
            assert ask(rtde.SETUP_OUTPUTS, freq + b"actual_q,no_such_thing") == (79, b"\x00VECTOR6D,NOT_FOUND")
            assert ask(rtde.SETUP_OUTPUTS, freq + b"timestamp,actual_q,actual_TCP_force,runtime_state") == (
                79, b"\x01DOUBLE,VECTOR6D,VECTOR6D,UINT32")
            assert ask(rtde.SETUP_INPUTS, b"input_int_register_0,input_double_register_0") == (73, b"\x01INT32,DOUBLE")
            assert ask_b(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == (86, b"\x01")
            assert ask_b(rtde.SETUP_INPUTS, b"input_int_register_0") == (73, b"\x00IN_USE")  # a's input
            assert ask(rtde.START) == (83, b"\x01")
            ptype, body = ask(None)  # streamed at 125 Hz
            assert ptype == rtde.DATA_PACKAGE and body[0] == 1
            t, q, w, state = rtde.unpack_fields(["DOUBLE", "VECTOR6D", "VECTOR6D", "UINT32"], body[1:])
            np.testing.assert_array_equal(q, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
            assert w == [1, 2, 3, 4, 5, 6] and state == rtde.RUNTIME_STOPPED and t > 0
            got = ask(rtde.PAUSE)
            while got[0] == rtde.DATA_PACKAGE:  # packages streamed before the pause was read
                got = ask(None)
            assert got == (rtde.PAUSE, b"\x01")
        finally:
            a.close()
            b.close()


def test_a_cb3_controller_streams_at_125_hz_at_most():
    host = "127.0.3.8"
    with rtde.SimURController(host):  # the default: a CB3 UR5
        s, ask = _client(host)
        try:
            assert ask(rtde.REQUEST_PROTOCOL_VERSION, struct.pack(">H", 2)) == (86, b"\x01")
            assert ask(rtde.GET_URCONTROL_VERSION)[1][:4] == struct.pack(">I", 3)
            assert ask(rtde.SETUP_OUTPUTS, struct.pack(">d", 500.0) + b"actual_q") == (79, b"\x00VECTOR6D")
            assert ask(rtde.SETUP_OUTPUTS, struct.pack(">d", 125.0) + b"actual_q") == (79, b"\x01VECTOR6D")
        finally:
            s.close()
