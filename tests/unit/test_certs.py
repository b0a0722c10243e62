"""The certificates ``kust certs`` makes and the checks a node's TLS settings pass before zenoh sees them
(nodes.access): file modes, names, pairs, and one line naming the setting and the file for each mistake."""

from __future__ import annotations

import argparse
import json
import os
import stat
import subprocess
import sys

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from nodes import access
from nodes.runtime import add_node_args, config_from_args

NODES = {"coordinator": "coordinator", "screener-1": "screener", "recorder": "recorder"}


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("c") / "certs"
    paths = access.make_certificates(str(d), NODES, hosts=["127.0.0.1", "coord.example"], days=2)
    return str(d), paths


def _cert(path):
    with open(path, "rb") as fh:
        return x509.load_pem_x509_certificate(fh.read())


def test_one_certificate_per_node_signed_by_the_runs_ca(certs):
    d, paths = certs
    assert set(paths) == {"ca", *NODES}
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    ca = _cert(paths["ca"][0])
    assert not os.path.exists(os.path.join(d, "ca.key"))  # nobody can sign another node in later
    for nid in NODES:
        cert_path, key_path = paths[nid]
        assert stat.S_IMODE(os.stat(key_path).st_mode) == 0o600
        c = _cert(cert_path)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == nid
        assert c.issuer == ca.subject
        c.verify_directly_issued_by(ca)
        eku = c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
    san = _cert(paths["coordinator"][0]).extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert san.get_values_for_type(x509.DNSName) == ["coord.example"]
    index = json.loads(open(os.path.join(d, "nodes.json")).read())
    assert access.read_certs_index(d) == NODES == index["nodes"]


def test_the_rules_for_certificates_name_common_names():
    ids = {n: {"role": r} for n, r in NODES.items()}
    by_cert = access.tls_acl("r1", NODES)
    assert {s["id"]: s for s in by_cert["subjects"]} == {
        "s-recorder": {"id": "s-recorder", "cert_common_names": ["recorder"]},
        "s-screener-1": {"id": "s-screener-1", "cert_common_names": ["screener-1"]}}
    both = access.acl_config("r1", ids, by_cert=True)
    assert {"id": "s-screener-1", "usernames": ["screener-1"], "cert_common_names": ["screener-1"]} in both["subjects"]
    assert all("cert_common_names" not in s for s in access.acl_config("r1", ids)["subjects"])
    assert by_cert["rules"] == both["rules"] and by_cert["default_permission"] == "deny"


def _cfg(tmp_path, *argv, toml=None, role="screener"):
    p = argparse.ArgumentParser()
    add_node_args(p)
    if toml is not None:
        (tmp_path / "node.toml").write_text(toml)
        argv = ("--config", str(tmp_path / "node.toml"), *argv)
    return config_from_args(role, p.parse_args(["--run", "r1", *argv]))


def test_tls_dir_gives_the_node_its_own_files(certs, tmp_path):
    d, _ = certs
    cfg = _cfg(tmp_path, "--id", "screener-1", "--tls", d, "--connect", "tls/127.0.0.1:7447")
    fields = access.tls_fields(cfg.tls_dir, cfg.node_id)
    assert fields["connect_certificate"] == os.path.join(os.path.abspath(d), "screener-1.pem")
    assert fields["enable_mtls"] is True and fields["verify_name_on_connect"] is True


@pytest.mark.parametrize("argv, expected", [
    (["--id", "screener-9", "--connect", "tls/127.0.0.1:7447"], "no certificate for node 'screener-9'"),
    (["--id", "screener-1", "--connect", "tcp/127.0.0.1:7447"], "expected a tls/HOST:PORT endpoint with --tls"),
    (["--id", "coordinator", "--listen", "tls/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:7448"],
     "--listen tcp/127.0.0.1:7448: expected a tls/HOST:PORT endpoint"),
])
def test_tls_dir_mistakes_are_one_line(certs, tmp_path, argv, expected):
    d, _ = certs
    with pytest.raises(ValueError) as exc:
        _cfg(tmp_path, "--tls", d, *argv)
    assert expected in str(exc.value) and "\n" not in str(exc.value)


def test_a_key_readable_by_others_is_refused(certs, tmp_path):
    d, _ = certs
    import shutil

    loose = tmp_path / "loose"
    shutil.copytree(d, loose)
    os.chmod(loose / "screener-1.key", 0o640)
    with pytest.raises(ValueError, match=r"connect_private_key: .*screener-1.key: expected a private key readable by its owner only"):
        _cfg(tmp_path, "--id", "screener-1", "--tls", str(loose), "--connect", "tls/127.0.0.1:7447")


def test_zenoh_table_tls_files_are_checked(certs, tmp_path):
    d, paths = certs
    ca, (cert, key), (_, other_key) = paths["ca"][0], paths["screener-1"], paths["recorder"]
    ep = ("--connect", "tls/127.0.0.1:7447")
    good = f'[zenoh]\n"transport/link/tls" = {{ root_ca_certificate = "{ca}", connect_certificate = "{cert}", connect_private_key = "{key}", enable_mtls = true }}\n'
    assert _cfg(tmp_path, *ep, toml=good).zenoh["transport/link/tls"]["enable_mtls"] is True
    cases = {
        f'[zenoh]\n"transport/link/tls/root_ca_certificate" = "{tmp_path}/nope.pem"\n':
            r'\[zenoh\] "transport/link/tls" root_ca_certificate: cannot read .*nope.pem: No such file',
        f'[zenoh]\n"transport/link/tls/root_ca_certificate" = "{cert}"\n': r"root_ca_certificate: .*expected a CA certificate",
        f'[zenoh]\n"transport/link/tls" = {{ root_ca_certificate = "{ca}", connect_certificate = "{cert}", connect_private_key = "{other_key}" }}\n':
            r"connect_private_key: .*recorder.key is not the private key of .*screener-1.pem",
        f'[zenoh]\n"transport/link/tls" = {{ root_ca_certificate = "{ca}", connect_certificate = "{cert}" }}\n':
            r"connect_private_key: expected it with connect_certificate",
        f'[zenoh]\n"transport/link/tls" = {{ root_ca_certificate = "{ca}", connect_certificate = "{key}", connect_private_key = "{key}" }}\n':
            r"connect_certificate: .*expected a PEM certificate",
        f'[zenoh]\n"transport/link/tls" = {{ connect_certificate = "{cert}", connect_private_key = "{key}" }}\n':
            r"root_ca_certificate: expected the run's CA",
        f'[zenoh]\n"transport/link/tls" = {{ root_ca_certificate = "{ca}", enable_mtls = "yes" }}\n': r"enable_mtls: expected true or false",
    }
    for toml, pattern in cases.items():
        with pytest.raises(ValueError, match=pattern) as exc:
            _cfg(tmp_path, *ep, toml=toml)
        assert str(tmp_path / "node.toml") in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ValueError, match="expected either --tls or"):
        _cfg(tmp_path, "--tls", d, "--id", "screener-1", *ep, toml=good)
    with pytest.raises(ValueError, match="expected TLS keys for a tls endpoint"):
        _cfg(tmp_path, "--listen", "tls/127.0.0.1:7447")


def test_kust_certs_command(tmp_path):
    out = tmp_path / "run-certs"
    p = subprocess.run([sys.executable, "-m", "kust", "certs", str(out), "--node", "coordinator=coordinator",
                        "--node", "screener-1=screener", "--hosts", "10.0.0.5", "coord.lan"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert sorted(os.listdir(out)) == ["ca.pem", "coordinator.key", "coordinator.pem", "nodes.json", "screener-1.key", "screener-1.pem"]
    for args, expected in (
        (["--node", "screener-1=screener"], "expected exactly one node with role coordinator"),
        (["--node", "coordinator=coordinator", "--node", "w=painter"], "expected a role among"),
        (["--node", "coordinator=coordinator", "--hosts", "a b"], "hosts: expected a DNS name or an IP address"),
    ):
        p = subprocess.run([sys.executable, "-m", "kust", "certs", str(tmp_path / "x"), *args], capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and expected in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
