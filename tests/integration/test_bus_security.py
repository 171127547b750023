"""The bus behind a TLS router with access control (the templates in ``configs/zenoh``), and a
vehicle's own session across a restarted router, on loopback.

Certificates are made in the test with the ``openssl`` command (skipped without it): a CA,
and a certificate per member signed by it, whose common name (CN) the router's access
control reads.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from common.errors import ConfigError
from gcs.bus import Bus, VehicleState, state_key, zenoh_config
from tests.integration import test_bus
from tests.integration.test_bus import CHILD, REPO, Spawn, endpoint, free_port
from tests.waiting import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]
TEMPLATES = REPO / "configs" / "zenoh"
SWARM = "test"
spawn = test_bus.spawn  #: the fixture: child processes, killed afterwards


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certificates(folder: Path, names: list[str],
                      valid_for: str = "IP:127.0.0.1,DNS:localhost") -> None:
    """``ca.pem`` and, per name, ``<name>.pem`` / ``<name>-key.pem`` (CN = name, valid for
    the subject alternative names ``valid_for``) in ``folder``."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
            "-subj", "/CN=qswarm test CA", cwd=folder)
    (folder / "ext.cnf").write_text(f"subjectAltName={valid_for}\n"
                                    "basicConstraints=CA:FALSE\n"
                                    "extendedKeyUsage=serverAuth,clientAuth\n")
    for name in names:
        openssl("req", *ec, "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
                "-subj", f"/CN={name}", cwd=folder)
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
                "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "ext.cnf",
                cwd=folder)


def from_template(name: str, certs: Path, port: int, member: str = "station") -> Path:
    """A copy of a template of ``configs/zenoh`` beside the certificates in ``certs`` (as the
    docs say: its relative paths are taken from its folder), with its port ``port`` and the
    member's certificate ``member``."""
    text = (TEMPLATES / name).read_text()
    text = text.replace("0.0.0.0:7447", f"127.0.0.1:{port}")
    text = text.replace("127.0.0.1:7447", f"127.0.0.1:{port}")
    text = re.sub(r"station(-key)?\.pem", lambda m: f"{member}{m[1] or ''}.pem", text)
    path = certs / f"{member}-{name}"
    path.write_text(text)
    return path


def seq(bus: Bus) -> int:
    """The sequence number of vehicle 1's latest state (-1: none yet)."""
    state = bus.latest(1)
    return -1 if state is None else state.seq


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_tls_router_with_access_control_lets_members_in_and_keeps_others_out(
        tmp_path: Path, spawn: Spawn) -> None:
    """``qswarm router --config router-tls-acl.json5``: a station and a vehicle with member
    certificates exchange states and liveliness over TLS; a session whose certificate is
    signed by the CA but whose CN is no member reaches the router, and neither its states
    nor its liveliness token get through; a session without a certificate, or on plain TCP,
    is not let in at all (a clear error)."""
    certs = tmp_path / "certs"
    certs.mkdir()
    make_certificates(certs, ["router", "station", "vehicle", "intruder"])
    port = free_port()
    router_cfg = from_template("router-tls-acl.json5", certs, port, "router")
    router = spawn("-m", "gcs", "router", "--config", str(router_cfg))
    lines = [router.read_line(timeout_s=15.0) for _ in range(3)]
    assert lines[1] == f"qswarm router: listening on tls/127.0.0.1:{port}", lines
    member = {m: zenoh_config(file=str(from_template("client-tls.json5", certs, port,
                                                       m)))
              for m in ("station", "vehicle", "intruder")}
    with Bus(member["station"], swarm=SWARM, own=[2]) as station, \
            Bus(member["vehicle"], swarm=SWARM, own=[1]) as vehicle, \
            Bus(member["intruder"], swarm=SWARM, own=[9]) as intruder:
        station.subscribe([1, 9])
        for k in range(150):
            vehicle.publish(VehicleState(1, k, k * 0.02, 1.0, 2.0, 3.0, 0, 0, 0, 0))
            intruder.publish(VehicleState(9, k, k * 0.02, 1.0, 2.0, 3.0, 0, 0, 0, 0))
            time.sleep(0.01)
        assert wait_for(lambda: seq(station) == 149, 5.0)
        assert 1 in station.alive()
        assert station.latest(9) is None and 9 not in station.alive()  # denied at the router
    bare = certs / "bare.json5"
    bare.write_text(re.sub(r"\s*connect_(private_key|certificate): [^\n]*", "",
                           (certs / "station-client-tls.json5").read_text()))
    plain = zenoh_config(mode="client", listen=[], connect=[endpoint(port)])
    for config in (zenoh_config(file=str(bare)), plain):
        with pytest.raises(ConfigError):
            Bus(config, swarm=SWARM, own=[3]).close()
    router.signal(signal.SIGTERM)
    assert router.read_line(timeout_s=10.0) == "qswarm router: stopped"


def test_a_vehicle_session_goes_on_in_sequence_across_a_restarted_router(
        spawn: Spawn) -> None:
    """A station and a vehicle, both clients of ``qswarm router``; the router is killed and
    started again on its port: the station's bus says it is cut off meanwhile (so no vehicle is
    lost for it), both sessions reconnect by themselves, the vehicle's session still owns it
    and its states go on in sequence: none dropped as foreign, forged, old, out of sequence or
    implausible. (A state that overtakes its session's liveliness token, at the start or on
    the reconnection, is not accepted until the token is seen: counted ``unowned``.)"""
    port = free_port()

    def router():
        child = spawn("-m", "gcs", "router", "--listen", endpoint(port))
        assert child.read_line(timeout_s=15.0).startswith("qswarm router: zid")
        assert child.read_line(timeout_s=10.0).endswith(endpoint(port))
        return child

    first = router()
    config = zenoh_config(mode="client", listen=[], connect=[endpoint(port)])
    with Bus(config, swarm=SWARM, own=[2]) as station:
        station.subscribe([1])
        spawn("-c", CHILD, "client", endpoint(port), "1", "2")  # vehicle 1, 50 Hz
        assert station.wait_for([1], timeout_s=15.0, need="alive")
        assert wait_for(lambda: seq(station) > 20, 10.0)
        owner, before = station.owner(1), seq(station)
        assert station.connected()
        first.stop()
        assert wait_for(lambda: not station.connected(), 5.0)
        assert wait_for(lambda: 1 not in station.alive(), 5.0)  # the token goes after the link
        cut_s = time.monotonic()
        router()
        assert wait_for(lambda: seq(station) > before + 50, 30.0)
        print(f"states flow again {time.monotonic() - cut_s:.1f} s after the router came back")
        assert station.connected() and 1 in station.alive() and station.owner(1) == owner
        dropped = station.dropped
        print(f"states ahead of their token: {dropped['unowned']}")
        assert not any(n for reason, n in dropped.items() if reason != "unowned"), dropped



# -- who may speak for a vehicle: signatures, a station layout, access control per station

SECRETS = {"gcs-a": b"a" * 32, "gcs-b": b"b" * 32, "gcs-c": b"c" * 32}


def client(port: int) -> zenoh.Config:
    """A client of the router session listening on ``port`` (:func:`hub`)."""
    return zenoh_config(mode="client", listen=[], connect=[endpoint(port)])


def hub(port: int) -> zenoh.Session:
    """A router session on ``port``, in this process: it relays between all the clients."""
    return zenoh.open(zenoh_config(mode="router", listen=[endpoint(port)]))


def position(k: int) -> float:
    """Vehicle 1's true x at its state ``k`` [m]."""
    return 0.05 * k


def true_state(sysid: int, k: int) -> VehicleState:
    return VehicleState(sysid, k, k * 0.02, position(k), 0.0, 2.0, 2.5, 0.0, 0.0, 0.0)


def fly(bus: Bus, sysid: int, ticks: range, before=None) -> None:
    """Publish ``sysid``'s true states at 50 Hz; ``before(k)`` is called before each one."""
    for k in ticks:
        if before is not None:
            before(k)
        bus.publish(true_state(sysid, k))
        time.sleep(0.02)


def zid(bus: Bus) -> str:
    """``bus``'s session id as :meth:`Bus.owner` gives it (32 hex digits)."""
    from gcs.bus.guard import zid_bytes

    return zid_bytes(bus.zid).hex()


def forged_from(payload: bytes, dx_m: float = 2.0) -> bytes:
    """The state in ``payload`` one sequence number on, ``dx_m`` further East."""
    state = VehicleState.decode(payload)
    return state._replace(seq=state.seq + 1, x_m=state.x_m + dx_m).encode()


def test_a_copied_attachment_on_a_newer_state_is_dropped_and_counted() -> None:
    """A default bus (``qswarm run``'s: no key given, so a random one for the session) signs
    every state. A session that follows vehicle 1's states and republishes each with seq + 1,
    2 m further East and the attachment copied reaches the observer, and every one is dropped
    as a bad signature; the observer takes only the true positions."""
    port = free_port()
    accepted: list[VehicleState] = []
    forged = [0]
    with hub(port), Bus(client(port), swarm=SWARM, own=[1]) as owner, \
            Bus(client(port), swarm=SWARM,
                on_state=lambda st, _t: accepted.append(st)) as observer, \
            zenoh.open(client(port)) as forger:
        key = state_key(SWARM, 1)
        seen: list[tuple[bytes, bytes]] = []
        # (to the other sessions only: its own subscriber must not forge its forgeries)
        publisher = forger.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE,
                                             congestion_control=zenoh.CongestionControl.BLOCK)

        def copy(sample: zenoh.Sample) -> None:
            attached = sample.attachment.to_bytes()
            seen.append((sample.payload.to_bytes(), attached))
            publisher.put(forged_from(sample.payload.to_bytes()), attachment=attached)
            forged[0] += 1

        subscriber = forger.declare_subscriber(key, copy)
        observer.subscribe([1])
        assert observer.wait_for([1], timeout_s=10.0, need="alive")
        fly(owner, 1, range(100))
        assert wait_for(lambda: observer.dropped["signature"] >= forged[0] > 50, 10.0), \
            (forged[0], observer.dropped)
        subscriber.undeclare()
    assert len(seen[0][1]) == 16 + 64  # the owner's session id and its Ed25519 signature
    assert accepted and all(st.x_m == position(st.seq) for st in accepted)
    assert observer.dropped["signature"] == forged[0]


def test_a_replayed_old_signed_state_is_dropped_and_counted() -> None:
    """States captured from the owner, validly signed, replayed in order once it has moved
    on: every one is old (the resync rule never takes a replay), the record stays the
    newest."""
    port = free_port()
    accepted: list[int] = []
    with hub(port), Bus(client(port), swarm=SWARM, own=[1]) as owner, \
            Bus(client(port), swarm=SWARM,
                on_state=lambda st, _t: accepted.append(st.seq)) as observer, \
            zenoh.open(client(port)) as replayer:
        key = state_key(SWARM, 1)
        captured: list[tuple[bytes, bytes]] = []
        subscriber = replayer.declare_subscriber(key, lambda s: captured.append(
            (s.payload.to_bytes(), s.attachment.to_bytes())))
        observer.subscribe([1])
        assert observer.wait_for([1], timeout_s=10.0, need="alive")
        fly(owner, 1, range(60))
        assert wait_for(lambda: len(captured) >= 50 and seq(observer) == 59, 10.0)
        subscriber.undeclare()
        replayed = captured[:50]
        for payload, attached in replayed:
            replayer.put(key, payload, attachment=attached)
        assert wait_for(lambda: observer.dropped["old"] >= len(replayed), 10.0), \
            observer.dropped
        assert seq(observer) == 59 and observer.dropped["resync"] == 0
    assert accepted == sorted(set(accepted))  # strictly increasing: no replay got in


def layout_file(folder: Path, stations: dict[str, list[int]]) -> Path:
    """``qswarm stations`` run for ``stations`` with the keys of :data:`SECRETS` (written to
    ``folder``); the layout file it printed."""
    args = []
    for name, vehicles in stations.items():
        (folder / f"{name}.key").write_text(SECRETS[name].hex())
        args.append(f"{name}:{','.join(map(str, vehicles))}:{folder / f'{name}.key'}")
    out = subprocess.run([sys.executable, "-m", "gcs", "stations", *args], cwd=REPO,
                         capture_output=True, text=True, check=True, timeout=60)
    path = folder / "stations.yaml"
    path.write_text(out.stdout)
    return path


def test_a_member_key_cannot_speak_for_another_stations_vehicle(tmp_path: Path) -> None:
    """Station gcs-b, with its own key of the layout, claims vehicle 1 (gcs-a's) before gcs-a
    does and publishes states for it, and signs states with gcs-a's session id copied: an
    observer pinned to the layout ignores the claim (gcs-a owns vehicle 1) and drops every
    forged state, counted as foreign or as a bad signature; without the layout the first
    claim would have owned the vehicle."""
    from gcs.bus.guard import attachment, zid_bytes
    from gcs.bus.keys import SigningKey
    from gcs.bus.stations import load_layout, pinned

    stations = load_layout(layout_file(tmp_path, {"gcs-a": [1], "gcs-b": [2]}))
    port = free_port()
    accepted: list[VehicleState] = []
    with hub(port), Bus(client(port), swarm=SWARM, pinned=pinned(stations),
                        on_state=lambda st, _t: accepted.append(st)) as observer, \
            Bus(client(port), swarm=SWARM, own=[1], key=SECRETS["gcs-b"],
                time_base="sim") as claim, \
            zenoh.open(client(port)) as raw:
        observer.subscribe([1])
        unpinned = Bus(client(port), swarm=SWARM)
        with unpinned:
            unpinned.subscribe([1])
            assert wait_for(lambda: 1 in unpinned.alive(), 10.0)
            assert unpinned.owner(1) == zid(claim)  # unpinned, the first claim owns it
        for k in range(20):
            claim.publish(VehicleState(1, 10**5 + k, 0.0, 2.0, 0.0, 2.0, 0, 0, 0, 0))
        with Bus(client(port), swarm=SWARM, own=[1], key=SECRETS["gcs-a"]) as station_a:
            assert wait_for(lambda: observer.owner(1) == zid(station_a), 10.0)
            owner = zid_bytes(station_a.zid)
            b_key, key = SigningKey(SECRETS["gcs-b"]), state_key(SWARM, 1)
            # (BLOCK, as the claim's sim-time bus: a full queue delays a forgery, never drops
            # it, so every one reaches the observer and is counted)
            forger = raw.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

            def forge(k: int) -> None:
                claim.publish(VehicleState(1, 2 * 10**5 + k, k * 0.02, position(k) + 2.0,
                                           0.0, 2.0, 2.5, 0, 0, 0))
                payload = true_state(1, k + 1)._replace(x_m=position(k) + 2.0).encode()
                forger.put(payload, attachment=attachment(key, payload, owner, b_key))

            fly(station_a, 1, range(100), before=forge)
            assert wait_for(lambda: observer.dropped["foreign"] >= 100
                              and observer.dropped["signature"] >= 100
                              and seq(observer) == 99, 10.0), observer.dropped
            assert observer.claimants(1) == 1
    assert accepted and all(st.x_m == position(st.seq) for st in accepted)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_the_router_denies_a_member_certificate_another_stations_vehicle(
        tmp_path: Path, spawn: Spawn) -> None:
    """``qswarm router --stations FILE``: the access control generated from the layout lets
    each station's certificate claim and publish only its own vehicles. gcs-b's certificate
    claims vehicle 1 (gcs-a's) first and puts states for it: an observer (gcs-c, not even
    pinned to the layout) never receives one (none dropped as foreign: none arrived), sees gcs-a
    own vehicle 1 and gcs-b fly vehicle 2."""
    certs = tmp_path / "certs"
    certs.mkdir()
    make_certificates(certs, ["router", "gcs-a", "gcs-b", "gcs-c"])
    layout = layout_file(tmp_path, {"gcs-a": [1], "gcs-b": [2], "gcs-c": [3]})
    port = free_port()
    router_cfg = from_template("router-tls-acl.json5", certs, port, "router")
    router = spawn("-m", "gcs", "router", "--config", str(router_cfg), "--stations",
                   str(layout), "--swarm", SWARM)
    lines = [router.read_line(timeout_s=15.0) for _ in range(3)]
    assert lines[2].startswith("qswarm router: ready"), lines
    member = {m: zenoh_config(file=str(from_template("client-tls.json5", certs, port,
                                                       m)))
              for m in ("gcs-a", "gcs-b", "gcs-c")}
    with Bus(member["gcs-c"], swarm=SWARM) as observer, \
            Bus(member["gcs-b"], swarm=SWARM, own=[1], key=SECRETS["gcs-b"]) as claim, \
            Bus(member["gcs-b"], swarm=SWARM, own=[2], key=SECRETS["gcs-b"]) as station_b:
        observer.subscribe([1, 2])
        assert observer.wait_for([2], timeout_s=10.0, need="alive")
        fly(station_b, 2, range(10), before=lambda k: claim.publish(true_state(1, 10**5 + k)))
        with Bus(member["gcs-a"], swarm=SWARM, own=[1], key=SECRETS["gcs-a"]) as station_a:
            fly(station_a, 1, range(100), before=lambda k: (
                claim.publish(true_state(1, 2 * 10**5 + k)),
                station_b.publish(true_state(2, 10 + k))))
            assert wait_for(lambda: seq(observer) == 99
                              and (st := observer.latest(2)) is not None and st.seq == 109,
                              10.0)
            assert observer.owner(1) == zid(station_a) and observer.claimants(1) == 1
    # a forgery let through while gcs-a owns vehicle 1 would be foreign (a state of gcs-a's
    # that overtakes its token is unowned: not counted here)
    dropped = observer.dropped
    assert dropped["foreign"] == dropped["signature"] == 0, dropped
