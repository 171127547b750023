"""The station layout: which station flies which vehicles, and the key that signs their
states; ``qswarm stations`` prints one.

A layout file (YAML) names every station of a swarm, its vehicles and the Ed25519 public key
its bus signs with (derived from its ``--signing-key`` file, :class:`gcs.bus.keys.SigningKey`)::

    stations:
      gcs-a: {vehicles: [1, 2, 3], public_key: "5f0c...e1"}   # 64 hex digits
      gcs-b: {vehicles: [4, 5], public_key: "9a7d...02"}

``qswarm gcs --stations FILE`` pins each vehicle's states to its station's key: a state, or a
liveliness claim, signed with any other key is dropped, so one station's key cannot speak for
another station's vehicles. ``qswarm router --stations FILE`` turns the same layout into
Zenoh access control by key expression (:func:`access_control`): the certificate whose common
name is a station's name may put states, serve queries and hold liveliness tokens only on its
own vehicles' keys, and read everything of the swarm.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from common.config import read_yaml
from common.errors import ConfigError
from gcs.bus.codec import check_swarm
from gcs.bus.keys import PUBLIC_SIZE, SigningKey, Verifier

#: a station's name: also its certificate's common name
_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_FIELDS = ("vehicles", "public_key")
#: Zenoh messages a session sends to claim and serve a vehicle (ingress: only its station)
_OWNER_MESSAGES = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
#: Zenoh messages a session sends to read the swarm (every station)
_READER_MESSAGES = ["declare_subscriber", "query", "declare_liveliness_subscriber",
                    "liveliness_query"]


@dataclass(frozen=True)
class Station:
    """One station of a layout: its name, its vehicles and its bus's public key."""

    name: str
    vehicles: tuple[int, ...]
    public_key: bytes


def load_layout(path: str | Path) -> list[Station]:
    """The stations of a layout file; :class:`ConfigError` naming the file and key if it is
    not one (an unknown key, a bad name or key, a vehicle in two stations)."""
    source = str(path)
    data = read_yaml(Path(path))
    if set(data) != {"stations"} or not isinstance(data["stations"], dict) \
            or not data["stations"]:
        raise ConfigError(source, "stations", "expected one key, stations: a mapping of "
                          "station names to {vehicles, public_key}")
    stations, seen = [], {}
    for name, entry in data["stations"].items():
        where = f"stations.{name}"
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            raise ConfigError(source, where, "a name is 1-64 characters of A-Z a-z 0-9 _ . - "
                              "(its certificate's common name)")
        if not isinstance(entry, dict) or set(entry) != set(_FIELDS):
            raise ConfigError(source, where, "expected {vehicles: [sysids], public_key: hex}")
        vehicles = entry["vehicles"]
        if not isinstance(vehicles, list) or not vehicles or not all(
                isinstance(s, int) and not isinstance(s, bool) and 1 <= s <= 255
                for s in vehicles):
            raise ConfigError(source, f"{where}.vehicles", "expected a list of system ids "
                              "1..255")
        for sysid in vehicles:
            if sysid in seen:
                raise ConfigError(source, f"{where}.vehicles",
                                  f"vehicle {sysid} is also station {seen[sysid]}'s")
            seen[sysid] = name
        try:
            if not isinstance(entry["public_key"], str):
                raise ValueError
            public = bytes.fromhex(entry["public_key"])
            Verifier(public)
        except ValueError:
            raise ConfigError(source, f"{where}.public_key", f"expected {2 * PUBLIC_SIZE} hex "
                              "digits (qswarm stations prints them)") from None
        stations.append(Station(name, tuple(vehicles), public))
    return stations


def pinned(stations: list[Station]) -> dict[int, bytes]:
    """The public key that owns each vehicle of the layout."""
    return {sysid: s.public_key for s in stations for sysid in s.vehicles}


def station_vehicles(path: str, stations: list[Station], key: bytes | None,
                     key_file: str | None, vehicles: list[int] | None) -> list[int]:
    """The vehicles a station with ``key`` (read from ``key_file``) flies under the layout
    in ``path``: ``vehicles`` if every one of them is its station's, by default all of its
    station's; :class:`ConfigError` otherwise."""
    if key is None:
        raise ConfigError("--stations", path, "needs --signing-key FILE, the station's key "
                          "that the layout names")
    public = SigningKey(key).public
    mine = [s for s in stations if s.public_key == public]
    if not mine:
        raise ConfigError(path, "stations", f"no station has the public key of --signing-key "
                          f"{key_file} ({public.hex()})")
    owned = sorted({sysid for s in mine for sysid in s.vehicles})
    if vehicles is None:
        return owned
    others = sorted(set(vehicles) - set(owned))
    if others:
        raise ConfigError(path, "stations", f"vehicles {others} are not those of the station "
                          f"of --signing-key {key_file} ({owned})")
    return vehicles


def access_control(stations: list[Station], swarm: str) -> dict:
    """Zenoh's ``access_control`` configuration for the layout's stations on swarm ``swarm``:
    default deny; each station's certificate (common name = its name) may read the whole
    swarm and claim and serve only its own vehicles."""
    check_swarm(swarm)
    everything = [f"qswarm/{swarm}/**"]
    names = [s.name for s in stations]
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": _READER_MESSAGES, "key_exprs": everything},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": _OWNER_MESSAGES, "key_exprs": everything},
    ]
    subjects = [{"id": f"station-{name}", "cert_common_names": [name]} for name in names]
    policies = [{"rules": ["read", "deliver"], "subjects": [f"station-{n}" for n in names]}]
    for station in stations:
        rules.append({
            "id": f"own-{station.name}", "permission": "allow", "flows": ["ingress"],
            "messages": _OWNER_MESSAGES,
            "key_exprs": [key for sysid in station.vehicles for key in (
                f"qswarm/{swarm}/vehicle/{sysid}/state",
                f"qswarm/{swarm}/vehicle/{sysid}/alive/**")],
        })
        policies.append({"rules": [f"own-{station.name}"],
                         "subjects": [f"station-{station.name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``qswarm stations NAME:SYSIDS:KEYFILE ...``."""
    parser.add_argument(
        "stations", nargs="+", metavar="NAME:SYSIDS:KEYFILE",
        help="a station: its name (its certificate's common name), its vehicles (1,2,3) and "
        "its --signing-key file, e.g. gcs-a:1,2,3:keys/gcs-a.key")


def run(args: argparse.Namespace) -> int:
    """Print the layout of ``args.stations`` (checked as :func:`load_layout` checks a file)."""
    from common.mavlink.signing import read_key_file

    lines = ["# qswarm station layout: qswarm gcs --stations FILE, qswarm router --stations "
             "FILE", "stations:"]
    seen: dict[int, str] = {}
    for item in args.stations:
        name, _, rest = item.partition(":")
        sysids, _, key_file = rest.partition(":")
        try:
            vehicles = [int(s) for s in sysids.split(",")]
        except ValueError:
            vehicles = []
        if not _NAME_RE.fullmatch(name) or not key_file or not vehicles \
                or not all(1 <= s <= 255 for s in vehicles):
            raise ConfigError("qswarm stations", item, "expected NAME:SYSIDS:KEYFILE, e.g. "
                              "gcs-a:1,2,3:keys/gcs-a.key")
        for sysid in vehicles:
            if sysid in seen:
                raise ConfigError("qswarm stations", item,
                                  f"vehicle {sysid} is also station {seen[sysid]}'s")
            seen[sysid] = name
        public = SigningKey(read_key_file(key_file)).public
        lines.append(f"  {name}: {{vehicles: [{', '.join(map(str, vehicles))}], "
                     f'public_key: "{public.hex()}"}}')
    sys.stdout.write("\n".join(lines) + "\n")
    return 0
