"""Mutual TLS with the shipped configs (config/zenoh-mtls.json5 for the machine's router,
config/zenoh-mtls-client.json5 for an operator), on tls/127.0.0.1 with a throwaway CA, router
and client certificates made at test time with the openssl command: a client whose
certificate the site CA signed commands the machine; a client without a certificate, or with
one from another CA, cannot open a session and the machine sees nothing of it. Also: every
shipped Zenoh config keeps multicast scouting off."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import zenoh

from daemon.cli._processes import free_port
from daemon.operator.client import OperatorClient
from daemon.operator.session import OperatorLinkError, session_config

CONFIG = Path(__file__).resolve().parents[2] / "config"
OPENSSL = shutil.which("openssl")


def _openssl(*args: str, cwd: Path) -> None:
    proc = subprocess.run([OPENSSL, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, f"openssl {' '.join(args)}: {proc.stderr}"


def make_ca(d: Path, name: str) -> None:
    """A self-signed CA `name`.pem / `name`-key.pem (P-256)."""
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "2",
             "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", "-keyout", f"{name}-key.pem", "-out", f"{name}.pem", cwd=d)


def make_cert(d: Path, ca: str, name: str, cn: str, usage: str, san: str | None = None) -> None:
    """`name`.pem / `name`-key.pem for common name `cn`, signed by CA `ca`."""
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-subj", f"/CN={cn}",
             "-keyout", f"{name}-key.pem", "-out", f"{name}.csr", cwd=d)
    ext = d / f"{name}.ext"
    lines = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature", f"extendedKeyUsage={usage}"]
    if san:
        lines.append(f"subjectAltName={san}")
    ext.write_text("\n".join(lines) + "\n")
    _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}-key.pem", "-CAcreateserial",
             "-days", "2", "-sha256", "-extfile", ext.name, "-out", f"{name}.pem", cwd=d)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """The site CA with the router's and alice's certificates; a second CA with mallory's."""
    if OPENSSL is None:
        pytest.skip("the openssl command is not installed (it makes the throwaway certificates)")
    d = tmp_path_factory.mktemp("pki")
    make_ca(d, "site-ca")
    make_cert(d, "site-ca", "router", "localhost", "serverAuth", "DNS:localhost,IP:127.0.0.1")
    make_cert(d, "site-ca", "alice", "alice.ex01.site.example", "clientAuth")
    make_ca(d, "other-ca")
    make_cert(d, "other-ca", "mallory", "mallory.ex01.site.example", "clientAuth")
    return d


def _tls(conf: zenoh.Config, **files: Path) -> zenoh.Config:
    for key, path in files.items():
        conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(path)))
    return conf


@pytest.fixture
def machine_endpoint() -> str:
    """The `machine` (tests/conftest.py) listens with TLS on a free loopback port."""
    return f"tls/127.0.0.1:{free_port()}"


@pytest.fixture
def machine_session(machine_endpoint, pki):
    """The shipped mutual-TLS router configuration, with the test's certificates."""
    return _tls(session_config("router", listen=[machine_endpoint], config_file=CONFIG / "zenoh-mtls.json5"),
                root_ca_certificate=pki / "site-ca.pem", listen_certificate=pki / "router.pem",
                listen_private_key=pki / "router-key.pem")


def client_conf(endpoint: str, pki: Path, cert: str | None, ca: str = "site-ca") -> zenoh.Config:
    """The shipped mutual-TLS client config pointed at the test router and files; with
    `cert` None, no client certificate at all."""
    conf = session_config("client", connect=[endpoint], config_file=CONFIG / "zenoh-mtls-client.json5", lease_ms=300)
    if cert is None:
        # the CA to check the router, nothing to prove who this client is
        conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(pki / f"{ca}.pem")}))
        return conf
    return _tls(conf, root_ca_certificate=pki / f"{ca}.pem", connect_certificate=pki / f"{cert}.pem",
                connect_private_key=pki / f"{cert}-key.pem")


def test_a_client_with_a_certificate_of_the_site_ca_commands(machine, pki):
    with OperatorClient(client_conf(machine.endpoint, pki, "alice"), "ex01", "alice") as alice:
        reply = alice.command("enable", lease_ms=300)
        assert reply["ok"] and reply["state"]["controller"] == "alice"
        assert alice.query("status")["data"]["operators"] == ["alice"]
    assert machine.status()["commands_accepted"] == 1


@pytest.mark.parametrize("cert,ca", [(None, "site-ca"), ("mallory", "site-ca")], ids=["no-client-cert", "cert-of-another-ca"])
def test_a_client_without_a_good_certificate_is_refused(machine, pki, cert, ca):
    client = OperatorClient(client_conf(machine.endpoint, pki, cert, ca), "ex01", "mallory")
    try:
        with pytest.raises(OperatorLinkError, match="cannot open the session"):
            client.connect()
    finally:
        client.close()
    status = machine.status()
    assert status["operators"] == [] and status["commands_accepted"] == 0 and status["controller"] is None


def test_a_plain_tcp_client_is_refused(machine):
    plain = machine.endpoint.replace("tls/", "tcp/")
    client = OperatorClient(session_config("client", connect=[plain], lease_ms=300), "ex01", "mallory")
    try:
        with pytest.raises(OperatorLinkError):
            client.connect()
    finally:
        client.close()
    assert machine.status()["operators"] == []


@pytest.mark.parametrize("path", sorted(CONFIG.glob("zenoh*.json5")), ids=lambda p: p.name)
def test_every_shipped_zenoh_config_has_multicast_scouting_off(path):
    conf = zenoh.Config.from_file(str(path))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
