"""The station layout (``qswarm stations``, ``--stations FILE``): the file it prints, its
checks, the vehicles a station's key may fly and the access control made from it."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from common.errors import ConfigError
from gcs.bus.keys import SigningKey
from gcs.bus.stations import access_control, load_layout, pinned, run, station_vehicles
from gcs.cli.run import bus_owners

SECRETS = {"gcs-a": b"a" * 32, "gcs-b": b"b" * 32}


def write_layout(tmp_path: Path, capsys) -> Path:
    items = []
    for name, vehicles in (("gcs-a", "1,2,3"), ("gcs-b", "4,5")):
        (tmp_path / f"{name}.key").write_text(SECRETS[name].hex())
        items.append(f"{name}:{vehicles}:{tmp_path / f'{name}.key'}")
    assert run(argparse.Namespace(stations=items)) == 0
    path = tmp_path / "stations.yaml"
    path.write_text(capsys.readouterr().out)
    return path


def test_qswarm_stations_prints_a_layout_that_pins_each_vehicle_to_its_stations_key(
        tmp_path, capsys):
    stations = load_layout(write_layout(tmp_path, capsys))
    a, b = SigningKey(SECRETS["gcs-a"]).public, SigningKey(SECRETS["gcs-b"]).public
    assert [(s.name, s.vehicles) for s in stations] == [("gcs-a", (1, 2, 3)), ("gcs-b", (4, 5))]
    assert pinned(stations) == {1: a, 2: a, 3: a, 4: b, 5: b}


def test_a_station_flies_only_its_own_vehicles_under_a_layout(tmp_path, capsys):
    path = str(write_layout(tmp_path, capsys))
    stations = load_layout(path)
    key_a = SECRETS["gcs-a"]
    assert station_vehicles(path, stations, key_a, "a.key", None) == [1, 2, 3]
    assert station_vehicles(path, stations, key_a, "a.key", [2]) == [2]
    with pytest.raises(ConfigError, match=r"vehicles \[4\] are not those"):
        station_vehicles(path, stations, key_a, "a.key", [3, 4])
    with pytest.raises(ConfigError, match="no station has the public key"):
        station_vehicles(path, stations, b"z" * 32, "z.key", None)
    with pytest.raises(ConfigError, match="needs --signing-key"):
        station_vehicles(path, stations, None, None, None)


@pytest.mark.parametrize(("text", "key"), [
    ("stations: {}", "stations"),
    ("stations: {'a b': {vehicles: [1], public_key: '00'}}", "stations.a b"),
    ("stations: {a: {vehicles: [0], public_key: '00'}}", "stations.a.vehicles"),
    ("stations: {a: {vehicles: [1], public_key: '00'}}", "stations.a.public_key"),
    ("stations: {a: {vehicles: [1], public_key: 12}}", "stations.a.public_key"),
    ("stations: {a: {vehicles: [1]}}", "stations.a"),
])
def test_a_bad_layout_is_one_config_error_naming_the_key(tmp_path, text, key):
    path = tmp_path / "stations.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as error:
        load_layout(path)
    assert error.value.source == str(path) and error.value.key == key


def test_a_vehicle_in_two_stations_is_refused(tmp_path, capsys):
    path = write_layout(tmp_path, capsys)
    path.write_text(path.read_text().replace("[4, 5]", "[3, 4, 5]"))
    with pytest.raises(ConfigError, match="vehicle 3 is also station gcs-a's"):
        load_layout(path)


def test_the_access_control_lets_each_certificate_claim_only_its_own_vehicles(
        tmp_path, capsys):
    acl = access_control(load_layout(write_layout(tmp_path, capsys)), "s1")
    assert acl["default_permission"] == "deny"
    rules = {rule["id"]: rule for rule in acl["rules"]}
    assert rules["own-gcs-b"]["flows"] == ["ingress"] and "put" in rules["own-gcs-b"]["messages"]
    assert rules["own-gcs-b"]["key_exprs"] == [
        "qswarm/s1/vehicle/4/state", "qswarm/s1/vehicle/4/alive/**",
        "qswarm/s1/vehicle/5/state", "qswarm/s1/vehicle/5/alive/**"]
    assert "put" not in rules["read"]["messages"] and rules["deliver"]["flows"] == ["egress"]
    assert {"id": "station-gcs-a", "cert_common_names": ["gcs-a"]} in acl["subjects"]


def test_a_station_without_a_layout_says_in_one_line_that_owners_are_not_pinned(capsys):
    args = argparse.Namespace(stations=None, vehicles=[1, 2], signing_key=None)
    assert bus_owners(args, None, [1, 2, 3]) == ([1, 2], None)
    assert capsys.readouterr().err.count("bus owners not pinned") == 1
    args.vehicles = None  # every vehicle its own: nobody else to speak for them
    assert bus_owners(args, None, [1, 2, 3]) == ([1, 2, 3], None)
    assert capsys.readouterr().err == ""
