"""The bus's wire encoding, key layout and Zenoh configuration checks (no network)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from common.errors import ConfigError
from gcs.bus import STATE_SIZE, DecodeError, StateFlags, VehicleState, alive_key, state_key
from gcs.bus.codec import PROTOCOL_VERSION
from gcs.bus.config import check_endpoint, zenoh_config

FLOAT_FIELDS = ("t_s", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "yaw_rad")


def states(floats: st.SearchStrategy[float]) -> st.SearchStrategy[VehicleState]:
    return st.builds(
        VehicleState,
        sysid=st.integers(1, 255),
        seq=st.integers(0, 2**32 - 1),
        flags=st.integers(0, 15).map(StateFlags),
        **{name: floats for name in FLOAT_FIELDS},
    )


def example(**changes: object) -> VehicleState:
    fields = dict.fromkeys(FLOAT_FIELDS, 0.5) | {"sysid": 3, "seq": 7} | changes
    return VehicleState(**fields)  # type: ignore[arg-type]


@given(states(st.floats(allow_nan=False)))
def test_round_trip_preserves_every_field(state: VehicleState) -> None:
    assert VehicleState.decode(state.encode()) == state


@given(states(st.floats()))
def test_round_trip_is_bit_exact_including_nan_and_inf(state: VehicleState) -> None:
    data = state.encode()
    assert len(data) == STATE_SIZE == 72
    assert VehicleState.decode(data).encode() == data


def test_layout_is_little_endian_as_documented() -> None:
    data = example(sysid=9, seq=0x01020304, x_m=1.0, flags=StateFlags.ARMED).encode()
    assert data[0] == PROTOCOL_VERSION
    assert data[1] == 9
    assert data[2:6] == bytes([4, 3, 2, 1])
    assert struct.unpack_from("<d", data, 14) == (1.0,)
    assert struct.unpack_from("<H", data, 70) == (1,)


@pytest.mark.parametrize("size", [0, 1, STATE_SIZE - 1, STATE_SIZE + 1, 1000])
def test_wrong_length_is_rejected(size: int) -> None:
    with pytest.raises(DecodeError, match=f"{STATE_SIZE} bytes, got {size}"):
        VehicleState.decode(bytes(size))


@pytest.mark.parametrize("version", [0, PROTOCOL_VERSION + 1, 255])
def test_wrong_version_is_rejected(version: int) -> None:
    data = bytes([version]) + example().encode()[1:]
    with pytest.raises(DecodeError, match=f"version {version}"):
        VehicleState.decode(data)


@pytest.mark.parametrize(
    ("offset", "value", "problem"),
    [(1, b"\x00", "system id"), (70, b"\x40\x00", "flag bits")],
)
def test_invalid_field_is_rejected(offset: int, value: bytes, problem: str) -> None:
    data = bytearray(example().encode())
    data[offset : offset + len(value)] = value
    with pytest.raises(DecodeError, match=problem):
        VehicleState.decode(bytes(data))


@pytest.mark.parametrize(
    "changes", [{"sysid": 0}, {"sysid": 256}, {"sysid": True}, {"seq": -1}, {"seq": 2**32}]
)
def test_out_of_range_state_cannot_be_built(changes: dict[str, int]) -> None:
    with pytest.raises(ValueError):
        example(**changes)


def test_key_layout() -> None:
    assert state_key("alpha-1", 12) == "qswarm/alpha-1/vehicle/12/state"
    assert alive_key("alpha-1", 12) == "qswarm/alpha-1/vehicle/12/alive"


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "a#b", "a?", "$x", "a b", "x" * 65])
def test_bad_swarm_id_is_rejected(swarm: str) -> None:
    with pytest.raises(ValueError, match="swarm id"):
        state_key(swarm, 1)


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tcp/[::1]:0", "udp/localhost:9"])
def test_good_endpoint_is_accepted(endpoint: str) -> None:
    assert check_endpoint(endpoint) == endpoint


@pytest.mark.parametrize("endpoint", ["nope", "tcp/127.0.0.1", "tcp/127.0.0.1:70000", "/x:1"])
def test_bad_endpoint_is_a_config_error(endpoint: str) -> None:
    with pytest.raises(ConfigError, match="zenoh endpoint"):
        zenoh_config(connect=[endpoint])


def test_bad_config_file_is_a_one_line_config_error(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text("{ mode: 'peer', listen: { endpoints: [")
    with pytest.raises(ConfigError) as info:
        zenoh_config(file=str(path))
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)
    assert ".rs:" not in str(info.value)


def test_embedded_default_is_loopback_peer_without_scouting() -> None:
    config = zenoh_config()
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("transport/link/tx/lease") == "1000"


@given(states(st.floats(allow_nan=False)))
def test_a_checked_state_is_the_state_of_its_fields(state: VehicleState) -> None:
    """What Bus.publish_values records of an own state without decoding its payload."""
    fields = [getattr(state, f) for f in VehicleState._fields]
    built = VehicleState.checked(*fields[:-1], int(state.flags))
    assert built == state == VehicleState.decode(state.encode())
    assert type(built.flags) is StateFlags and type(built) is VehicleState
    with pytest.raises(AttributeError):  # immutable
        built.x_m = 0.0  # type: ignore[misc]
