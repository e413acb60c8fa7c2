import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spec.errors import WireError
from spec.geometry import Polytope
from spec.messages import DropConstraints, HubCommand, PlanReport, Replan
from spec.wire import (
    MAX_PAYLOAD_BYTES, AgentState, Control, HubStatus, InjectCommand, RegionsUpdate, decode, encode, message_types,
)


def _envelope(type_name, body, version=1):
    return msgpack.packb({"v": version, "type": type_name, "body": body}, use_bin_type=True)


def _nested(depth):
    value = 0
    for _ in range(depth):
        value = [value]
    return value


def samples():
    box = Polytope.box([0, 0], [1, 2])
    return [
        RegionsUpdate(3, 1.5, 2, {"wp1": box, "tri": Polytope.polygon([(0, 0), (1, 0), (0, 1)])}, "inject move wp1"),
        AgentState("1", 4, 2.0, (1.0, -2.0, 0.5), 0.7, 1, ("wp1",)),
        Control("1", 4, 3, (0.1, -0.2), ((0.5, 0.4), (0.6, 0.5)), 0.02, 0.013, 0.05, True, "feasible", math.inf),
        InjectCommand("add", "rock", box),
        InjectCommand("remove", "rock", None),
        HubStatus(4, 0.25, {"wp1": "2"}, 3, True, "satisfied"),
        HubCommand("r", "1", 2, (DropConstraints("group/"), Replan(1, np.zeros((2, 4)), 0.3))),
    ]


@pytest.mark.parametrize("message", samples(), ids=lambda m: type(m).__name__)
def test_round_trip(message):
    back = decode(encode(message), type(message))
    assert type(back) is type(message)
    assert back.to_dict() == message.to_dict()


def test_plan_report_round_trip_with_infinite_robustness():
    report = PlanReport("r", "1", 1, 0, "feasible", np.zeros((3, 2)), np.zeros((3, 4)), np.zeros((2, 2)),
                        math.inf, 1.0, (1, 2))
    back = decode(encode(report), PlanReport)
    assert back.robustness == math.inf and back.constrained_steps == (1, 2)


def test_state_flat_is_velocity_along_heading():
    state = AgentState("1", 0, 0.0, (1.0, 2.0, math.pi / 2), 3.0)
    assert np.allclose(state.flat, [1.0, 2.0, 0.0, 3.0])


def test_registry_holds_env_and_hub_messages():
    assert {"RegionsUpdate", "AgentState", "Control", "InjectCommand", "HubStatus", "HubCommand",
            "PlanReport"} <= set(message_types())


@pytest.mark.parametrize("payload, problem", [
    (b"\xc1garbage", "not valid msgpack"),
    (b"", "not valid msgpack"),
    (msgpack.packb([1, 2, 3]), "not an mtlplan envelope"),
    (_envelope("AgentState", {}, version=2), "protocol version 2"),
    (_envelope("AgentState", {}, version=True), "protocol version"),
    (_envelope("Nope", {}), "unknown message type"),
    (_envelope("AgentState", [1]), "body is not a map"),
    (_envelope("AgentState", {"agent": "1"}), "missing field"),
    (_envelope("AgentState", {"agent": "1", "step": 0, "time": float("nan"), "pose": [0, 0, 0], "speed": 0,
                              "revision": 0, "touching": []}), "not finite"),
    (_envelope("AgentState", {"agent": "1", "step": 0, "time": 0.0, "pose": [0, float("inf"), 0], "speed": 0,
                              "revision": 0, "touching": []}), "not finite"),
    (_envelope("AgentState", {"agent": "1", "step": -1, "time": 0.0, "pose": [0, 0, 0], "speed": 0,
                              "revision": 0, "touching": []}), "outside"),
    (_envelope("AgentState", {"agent": 5, "step": 0, "time": 0.0, "pose": [0, 0, 0], "speed": 0,
                              "revision": 0, "touching": []}), "expected a string"),
    (_envelope("AgentState", {"agent": "1", "step": 0, "time": 0.0, "pose": [0, 0], "speed": 0,
                              "revision": 0, "touching": []}), "expected shape"),
    (_envelope("RegionsUpdate", {"step": 0, "time": 0.0, "revision": 0, "cause": "x",
                                 "regions": {"a": {"A": [[1, 0]], "b": [1]}}}), "bad polytope"),
    (_envelope("Control", {"agent": "1", "step": 0, "plan_step": 0, "accel": [0, 0], "wheels": [], "tube": 0,
                           "replan_s": None, "step_s": None, "late": False, "status": "feasible",
                           "robustness": None}), "sub-steps"),
    (_envelope("AgentState", {"agent": "1", "step": 0, "time": 0.0, "pose": _nested(40), "speed": 0,
                              "revision": 0, "touching": []}), "AgentState.pose"),  # deep nesting fails its field
])
def test_bad_payloads_raise_wire_error(payload, problem):
    with pytest.raises(WireError, match=problem):
        decode(payload)


def test_absurd_sizes_are_rejected_before_parsing():
    with pytest.raises(WireError, match="exceeds"):
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    huge_array = b"\xdd" + (10**6).to_bytes(4, "big") + b"\x00" * 10
    with pytest.raises(WireError, match="msgpack"):
        decode(huge_array)


def test_unexpected_type_is_rejected():
    data = encode(AgentState("1", 0, 0.0, (0, 0, 0), 0))
    with pytest.raises(WireError, match="got a AgentState, expected Control"):
        decode(data, Control)


def test_encode_refuses_nan_and_unregistered_types():
    with pytest.raises(WireError, match="not finite"):
        encode(Control("1", 0, 0, (float("nan"), 0.0), ((0.0, 0.0),), 0.0))
    with pytest.raises(WireError, match="not a registered"):
        encode(Polytope.box([0, 0], [1, 1]))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_escape_as_other_errors(data):
    try:
        decode(data)
    except WireError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_mutated_messages_decode_or_raise_wire_error(position, byte):
    for message in samples():
        data = bytearray(encode(message))
        data[position % len(data)] = byte
        try:
            decode(bytes(data))
        except WireError:
            pass
