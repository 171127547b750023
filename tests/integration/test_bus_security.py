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
import time
from pathlib import Path

import pytest

from gcs.bus import Bus, VehicleState, zenoh_config
from sitl.errors import ConfigError
from tests.integration import test_bus
from tests.integration.test_bus import CHILD, REPO, Spawn, endpoint, free_port
from tests.waiting import wait_for

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]
TEMPLATES = REPO / "configs" / "zenoh"
SWARM = "test"
spawn = test_bus.spawn  #: the fixture: child processes, killed afterwards


def openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def make_certificates(folder: Path, names: list[str]) -> None:
    """``ca.pem`` and, per name, ``<name>.pem`` / ``<name>-key.pem`` (CN = name, valid for
    127.0.0.1 and localhost) in ``folder``."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    openssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
            "-subj", "/CN=qswarm test CA", cwd=folder)
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n"
                                    "basicConstraints=CA:FALSE\n"
                                    "extendedKeyUsage=serverAuth,clientAuth\n")
    for name in names:
        openssl("req", *ec, "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
                "-subj", f"/CN={name}", cwd=folder)
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
                "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "ext.cnf",
                cwd=folder)


def from_template(name: str, out: Path, certs: Path, port: int, member: str = "station") -> Path:
    """A template of ``configs/zenoh`` with its certificate paths in ``certs``, its port
    ``port`` and the member's certificate ``member``."""
    text = (TEMPLATES / name).read_text()
    text = text.replace('"certs/', f'"{certs}/').replace("0.0.0.0:7447", f"127.0.0.1:{port}")
    text = text.replace("127.0.0.1:7447", f"127.0.0.1:{port}")
    text = re.sub(r"station(-key)?\.pem", lambda m: f"{member}{m[1] or ''}.pem", text)
    path = out / f"{member}-{name}"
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
    router_cfg = from_template("router-tls-acl.json5", tmp_path, certs, port, "router")
    router = spawn("-m", "gcs", "router", "--config", str(router_cfg))
    lines = [router.read_line(timeout_s=15.0) for _ in range(3)]
    assert lines[1] == f"qswarm router: listening on tls/127.0.0.1:{port}", lines
    member = {m: zenoh_config(file=str(from_template("client-tls.json5", tmp_path, certs, port,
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
    bare = tmp_path / "bare.json5"
    bare.write_text(re.sub(r"\s*connect_(private_key|certificate): [^\n]*", "",
                           (tmp_path / "station-client-tls.json5").read_text()))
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

