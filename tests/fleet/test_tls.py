"""TLS with mutual authentication and access control, configured as docs/hosts.md shows
(its three files, read from the docs), with a CA and certificates made here."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from setfleet.protocol.net import LOOPBACK
from setfleet.tools.bench.proxy import FaultProxy
from setfleet.tools.runtime.router import router_config
from helpers import free_port, run, scenario_file, summary

pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")]

DOCS = Path(__file__).parents[2] / "docs" / "hosts.md"
CERTS = "/etc/setfleet/certs"


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def make_ca(d: Path, name: str, leaves: tuple[str, ...]) -> None:
    d.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", f"/CN={name}", cwd=d)
    for n in leaves:
        _openssl("req", *ec, "-keyout", f"{n}.key", "-out", f"{n}.csr", "-subj", f"/CN={n}", cwd=d)
        (d / f"{n}.ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
        _openssl("x509", "-req", "-in", f"{n}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-out", f"{n}.pem", "-days", "2", "-extfile", f"{n}.ext", cwd=d)


def doc_files() -> dict[str, str]:
    """The files docs/hosts.md shows, by name: a line `NAME`, then its code block."""
    text = DOCS.read_text(encoding="utf-8")
    return dict(re.findall(r"^`([\w.-]+\.(?:json5|toml))`,.*?:\n\n```\w+\n(.*?)```", text, re.S | re.M))


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    make_ca(d / "good", "setfleet-test-ca", ("router", "fleet", "stranger"))
    make_ca(d / "rogue", "rogue-ca", ("fleet",))
    files = doc_files()
    assert set(files) == {"router.json5", "fleet.json5", "hosts.toml"}, sorted(files)
    for name, body in files.items():
        (d / name).write_text(body.replace(CERTS, str(d / "good")))
    return d


def client_conf(pki: Path, port: int, key: str | None, cert: str | None, ca: Path | None = None) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(pki / "fleet.json5"))
    tls = "transport/link/tls/"
    conf.insert_json5(tls + "root_ca_certificate", json.dumps(str(ca or pki / "good" / "ca.pem")))
    conf.insert_json5(tls + "connect_private_key", json.dumps(key))
    conf.insert_json5(tls + "connect_certificate", json.dumps(cert))
    if cert is None:
        conf.insert_json5(tls + "enable_mtls", "false")  # TLS that checks the router only
    conf.insert_json5("connect/endpoints", json.dumps([f"tls/{LOOPBACK}:{port}"]))
    return conf


@pytest.fixture
def router(pki):
    port = free_port()
    with zenoh.open(router_config([f"tls/{LOOPBACK}:{port}"], [], str(pki / "router.json5"))):
        yield port


def test_the_fleet_runs_over_mutual_tls_with_access_control_and_nothing_crosses_in_clear(pki, tmp_path):
    ground, air = free_port(), free_port()
    proxy = FaultProxy((LOOPBACK, ground), record=True).start()
    hosts = (pki / "hosts.toml").read_text().replace("7447", str(ground)).replace("7448", str(air))
    # The air host's uplink goes through the proxy, a listener on the wire.
    hosts = hosts.replace('name = "air"\n', f'name = "air"\nuplink = "tls/{LOOPBACK}:{proxy.port}"\n')
    (pki / f"hosts-{ground}.toml").write_text(hosts)
    out = tmp_path / "run"
    try:
        r = run(["run", str(scenario_file(tmp_path, steps=12)), "--out", str(out), "--quiet", "--no-rrd",
                 "--hosts", str(pki / f"hosts-{ground}.toml"), "--config", str(pki / "fleet.json5")], timeout=120)
    finally:
        proxy.close()
    assert r.returncode == 0, r.stderr
    s = summary(out)
    assert s["messages_recorded"] == s["messages_published"] == 12 * 13 and s["containment"]["violations"] == 0
    wire = bytes(proxy.bytes_seen)
    assert len(wire) > 20_000  # UAV 1's sets went that way, and the others' came back
    for clear in (b"setfleet/", b'"step"', b"undetected", b"MultiPolygon"):
        assert clear not in wire


def test_no_certificate_or_another_cas_cannot_connect(pki, router):
    good = pki / "good"
    with zenoh.open(client_conf(pki, router, str(good / "fleet.key"), str(good / "fleet.pem"))):
        pass  # the control: the fleet's certificate connects
    rogue = pki / "rogue"
    for key, cert in ((str(rogue / "fleet.key"), str(rogue / "fleet.pem")), (None, None)):
        t = time.monotonic()
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            zenoh.open(client_conf(pki, router, key, cert))
        assert time.monotonic() - t < 30  # refused, not hung


def test_a_certificate_outside_the_rules_cannot_publish_on_the_runs_keys(pki, router):
    good = pki / "good"
    got: list[bytes] = []
    arrived = threading.Event()

    def on(sample) -> None:
        got.append(bytes(sample.payload))
        if bytes(sample.payload) == b"from the fleet":
            arrived.set()

    key = "setfleet/acl-test/uav/0/estimate"
    with zenoh.open(client_conf(pki, router, str(good / "fleet.key"), str(good / "fleet.pem"))) as watcher, \
         zenoh.open(client_conf(pki, router, str(good / "fleet.key"), str(good / "fleet.pem"))) as fleet, \
         zenoh.open(client_conf(pki, router, str(good / "stranger.key"), str(good / "stranger.pem"))) as stranger:
        watcher.declare_subscriber("setfleet/**", on)
        time.sleep(1.0)  # the subscriber's declaration reaches the router
        for _ in range(5):
            stranger.put(key, b"from a stranger")
        time.sleep(0.5)
        fleet.put(key, b"from the fleet")  # the control: same key, same router, a name in the rules
        assert arrived.wait(10)
        time.sleep(0.5)
    assert got == [b"from the fleet"]
