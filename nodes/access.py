"""Who may join a run and what each node may say: credentials and zenoh's own access control.

The security model (docs/security.md): the coordinator is the run's zenoh router. It authenticates every
session that connects with zenoh's user/password authentication (``transport/auth/usrpwd``, a dictionary
of the run's identities) and filters what each authenticated identity may do with zenoh's access-control
rules (``access_control``: rules, subjects by username or TLS certificate common name, policies; default
deny). What the rules allow, for a run ``R`` (everything else is refused by the router):

- a worker ``I`` of role ``ROLE``: publish on ``kust/R/results/I``, ``kust/R/failures/I``,
  ``kust/R/status/I``, ``kust/R/rejected/I`` (a shooter also on ``kust/R/shooting/**``, keyed by task, not
  by worker: the coordinator checks those senders itself), ask ``kust/R/work/ROLE``, hold the token
  ``kust/R/alive/ROLE/I``, subscribe to ``kust/R/finished``; it receives only RunFinished and the replies
  to its own queries;
- the recorder and the launcher's observer: subscribe to everything of the run (and its liveliness); the
  recorder also publishes its own status and rejections and holds its own token;
- only the coordinator (the router itself, whose own publications are local) publishes tasks, RunConfig,
  candidates, stage summaries and RunFinished, and only it answers the work queue: no client may declare a
  queryable or reply.

``kust run`` makes fresh credentials per run (``make_credentials``) and hands each child its own in the
environment variable ``KUST_AUTH`` (inherited, never on a command line; /proc/<pid>/environ is readable
by the same user only). The coordinator writes the dictionary zenoh needs to a 0600 file in a private
0700 directory and removes it once its session is open. ``kust node --auth FILE`` reads the same JSON
from a file that must not be readable by group or others; ``python -m nodes.access`` writes such files
for a multi-machine run.

Across machines the links are TLS with client certificates: ``kust certs`` (``make_certificates``) makes
a run's CA and one certificate per node, common name = node id; ``kust node --tls DIR`` uses them
(``tls_fields``, checked by ``check_node_tls``), and the coordinator's rules then name each node by its
certificate's common name too (with passwords: username AND common name), so a worker's certificate
cannot act as the coordinator or as another worker.

This module is pure apart from the file helpers: no zenoh import (``apply_*`` take a config object with
zenoh's ``insert_json5``).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import stat
import sys
import tempfile
from dataclasses import dataclass

ENV_VAR = "KUST_AUTH"
FORMAT = "kust.auth/1"
OBSERVER_ROLES = ("recorder", "launcher")


@dataclass(frozen=True)
class Identity:
    """One node's credentials: zenoh username (the node id), password, role."""

    user: str
    password: str
    role: str
    cert_common_name: str = ""
    """With TLS client certificates: the certificate's common name that stands for this identity."""


@dataclass(frozen=True)
class Credentials:
    """Every identity of one run."""

    run_id: str
    identities: dict  # user -> Identity

    def user(self, name: str) -> Identity:
        return self.identities[name]


def make_credentials(run_id: str, nodes: dict) -> Credentials:
    """Fresh random passwords for ``nodes`` (node id -> role)."""
    return Credentials(run_id, {n: Identity(n, secrets.token_urlsafe(24), r) for n, r in nodes.items()})


def auth_doc(creds: Credentials, node_id: str) -> dict:
    """What one node gets: its own identity; the coordinator also gets every identity (its dictionary)."""
    me = creds.user(node_id)
    doc = {"format": FORMAT, "run_id": creds.run_id, "user": me.user, "password": me.password, "role": me.role}
    if me.role == "coordinator":
        doc["identities"] = {i.user: {"password": i.password, "role": i.role, "cert_common_name": i.cert_common_name}
                             for i in creds.identities.values()}
    return doc


def env_value(creds: Credentials, node_id: str) -> str:
    return json.dumps(auth_doc(creds, node_id))


def parse_auth(text: str, where: str) -> dict:
    """Check an auth document (JSON text); raises ValueError naming ``where`` and the field."""
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{where}: expected a {FORMAT} JSON document, got unparsable text ({str(exc)[:80]})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"{where}: expected a {FORMAT} JSON document")
    for k in ("run_id", "user", "password", "role"):
        if not isinstance(doc.get(k), str) or not doc[k]:
            raise ValueError(f"{where}: field {k!r}: expected a non-empty string")
    ids = doc.get("identities")
    if ids is not None:
        if not isinstance(ids, dict) or not all(isinstance(v, dict) and isinstance(v.get("password"), str)
                                                and isinstance(v.get("role"), str) for v in ids.values()):
            raise ValueError(f"{where}: field 'identities': expected user -> {{password, role}}")
    return doc


def auth_from_env(environ=None) -> dict | None:
    environ = os.environ if environ is None else environ
    text = environ.get(ENV_VAR)
    return None if not text else parse_auth(text, f"${ENV_VAR}")


def auth_from_file(path: str) -> dict:
    """Read an auth file; it must be a regular file readable by its owner only."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the auth file: {exc.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ValueError(f"{path}: expected a file readable by its owner only (chmod 600), got mode {stat.S_IMODE(st.st_mode):o}")
    with open(path, encoding="utf-8") as fh:
        return parse_auth(fh.read(), path)


# ------------------------------------------------------------------------------------------ the rules
def _rule(rid, messages, flows, keys):
    return {"id": rid, "permission": "allow", "messages": list(messages), "flows": list(flows), "key_exprs": list(keys)}


def acl_config(run_id: str, identities: dict, by_user: bool = True, by_cert: bool = False) -> dict:
    """zenoh's ``access_control`` section for a run (``identities``: user -> {role, cert_common_name?}).

    Each identity is one subject: its username (``by_user``, the usrpwd login) and, with TLS client
    certificates (``by_cert``, or when the identity names a ``cert_common_name``), its certificate's common
    name (the identity's ``cert_common_name``, else the node id, which is what ``make_certificates`` writes).
    zenoh matches a subject's lists as AND: a session gets an identity's rules only when it logged in as
    that user *and* presented that node's certificate, so a worker's certificate with another node's
    password (or the reverse) gets no rule at all, and default deny refuses everything it says."""
    R = f"kust/{run_id}"
    if not (by_user or by_cert):
        raise ValueError("acl_config: expected subjects by username, by certificate, or both")
    rules, subjects, policies = [], [], []
    for user, ident in sorted(identities.items()):
        role = ident["role"]
        if role == "coordinator":
            continue  # the router itself: its own messages are local
        sid = f"s-{user}"
        subj = {"id": sid}
        if by_user:
            subj["usernames"] = [user]
        if by_cert or ident.get("cert_common_name"):
            subj["cert_common_names"] = [ident.get("cert_common_name") or user]
        subjects.append(subj)
        mine = []
        if role in OBSERVER_ROLES:
            mine.append(_rule(f"{user}-watch", ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
                              ["ingress"], [f"{R}/**"]))
            mine.append(_rule(f"{user}-see", ["put", "liveliness_token", "reply"], ["egress"], [f"{R}/**"]))
            if role == "recorder":
                mine.append(_rule(f"{user}-say", ["put"], ["ingress"], [f"{R}/status/{user}", f"{R}/rejected/{user}"]))
                mine.append(_rule(f"{user}-matched", ["declare_subscriber"], ["egress"], [f"{R}/**"]))
                mine.append(_rule(f"{user}-token", ["liveliness_token"], ["ingress"], [f"{R}/alive/{role}/{user}"]))
        else:
            keys = [f"{R}/results/{user}", f"{R}/failures/{user}", f"{R}/status/{user}", f"{R}/rejected/{user}"]
            if role == "shooter":
                keys.append(f"{R}/shooting/**")
            mine.append(_rule(f"{user}-say", ["put"], ["ingress"], keys))
            # a publisher sends only where it knows a subscriber, so it must learn of the subscriptions
            # (kust/R/** of the recorder, kust/R/results/* of the coordinator: a rule matches a declared
            # key expression it includes) and of the work queue
            mine.append(_rule(f"{user}-matched", ["declare_subscriber", "declare_queryable"], ["egress"], [f"{R}/**"]))
            mine.append(_rule(f"{user}-ask", ["query"], ["ingress"], [f"{R}/work/{role}"]))
            mine.append(_rule(f"{user}-answer", ["reply"], ["egress"], [f"{R}/work/{role}"]))
            mine.append(_rule(f"{user}-token", ["liveliness_token"], ["ingress"], [f"{R}/alive/{role}/{user}"]))
            mine.append(_rule(f"{user}-listen", ["declare_subscriber"], ["ingress"], [f"{R}/finished"]))
            mine.append(_rule(f"{user}-hear", ["put"], ["egress"], [f"{R}/finished"]))
        rules += mine
        policies.append({"id": f"p-{user}", "rules": [r["id"] for r in mine], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def dictionary_text(identities: dict) -> str:
    """zenoh's usrpwd dictionary: one ``user:password`` per line (users and passwords have no ':')."""
    return "".join(f"{u}:{v['password']}\n" for u, v in sorted(identities.items()) if v["role"] != "coordinator")


def apply_client_auth(conf, ident) -> None:
    """A connecting session's user/password (``ident``: an Identity or an auth document)."""
    user, password = (ident.user, ident.password) if isinstance(ident, Identity) else (ident["user"], ident["password"])
    conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))


class RouterAuth:
    """The listening side: writes the dictionary to a private file, inserts usrpwd and access_control
    (subjects by username and, with ``by_cert`` — TLS client certificates required — also by certificate
    common name). ``cleanup()`` removes the file (zenoh reads it when the session opens)."""

    def __init__(self, doc: dict, by_cert: bool = False):
        self.doc = doc
        self.by_cert = by_cert
        self.dir = None
        self.path = None

    def apply(self, conf) -> None:
        ids = self.doc.get("identities") or {}
        self.dir = tempfile.mkdtemp(prefix="kust-auth-")  # mode 0700
        self.path = os.path.join(self.dir, "dictionary")
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(dictionary_text(ids))
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": self.doc["user"], "password": self.doc["password"],
                                                               "dictionary_file": self.path}))
        conf.insert_json5("access_control", json.dumps(acl_config(self.doc["run_id"], ids, by_cert=self.by_cert)))

    def cleanup(self) -> None:
        for p in (self.path, self.dir):
            if p:
                try:
                    (os.rmdir if p == self.dir else os.unlink)(p)
                except OSError:
                    pass
        self.path = self.dir = None


def write_auth_files(creds: Credentials, out_dir: str, only=None) -> dict:
    """One 0600 file per node (``<node id>.auth.json``) in ``out_dir`` (made 0700); node id -> path.
    ``only``: just these node ids (``kust run --remote-workers``: the workers that join from elsewhere)."""
    os.makedirs(out_dir, mode=0o700, exist_ok=True)
    os.chmod(out_dir, 0o700)
    paths = {}
    for node_id in (creds.identities if only is None else list(only)):
        path = os.path.join(out_dir, f"{node_id}.auth.json")
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            json.dump(auth_doc(creds, node_id), fh)
        os.chmod(path, 0o600)
        paths[node_id] = path
    return paths


# ------------------------------------------------------------------------------------------ certificates
CERTS_FORMAT = "kust.certs/1"
CA_COMMON_NAME = "kust run CA"


def _write_private(path: str, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (0600)."""
    if os.path.lexists(path):
        os.unlink(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _write_public(path: str, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o644)


def make_certificates(out_dir: str, nodes: dict, hosts=("localhost", "127.0.0.1"), days: int = 30,
                      ca_common_name: str = CA_COMMON_NAME) -> dict:
    """A run's TLS material in ``out_dir`` (made 0700): a fresh CA (``ca.pem``; its private key is never
    written, so no one can sign another certificate for the run), and for every node of ``nodes`` (node id
    -> role) ``<id>.pem`` and ``<id>.key`` (0600), common name = the node id (what the access-control
    rules name). The coordinator's certificate is also the listener's: it names ``hosts`` (DNS names or IP
    addresses the workers connect to; zenoh checks them, ``verify_name_on_connect``). ``nodes.json`` lists
    the nodes and roles (no secret: what the coordinator's rules are built from without passwords).

    Keys are ECDSA P-256, certificates valid from an hour ago for ``days`` days. Returns node id ->
    (certificate path, key path), plus ``"ca"`` -> (ca.pem, "")."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    if not nodes or list(nodes.values()).count("coordinator") != 1:
        raise ValueError("nodes: expected exactly one node with role coordinator")
    for nid in nodes:
        if not nid or any(c in nid for c in "/*$?# :") or nid in ("ca", "nodes"):
            raise ValueError(f"node id: expected an id without '/', '*', '$', '?', '#', ':' or spaces (not 'ca'), got {nid!r}")
    if not hosts:
        raise ValueError("hosts: expected at least one host name or address for the coordinator's certificate")
    if not isinstance(days, int) or days < 1:
        raise ValueError(f"days: expected a positive whole number, got {days!r}")
    sans = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h.strip("[]"))))
        except ValueError:
            if not h or any(c in h for c in " /:*"):
                raise ValueError(f"hosts: expected a DNS name or an IP address, got {h!r}") from None
            sans.append(x509.DNSName(h))
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(hours=1), now + datetime.timedelta(days=days)

    def name(cn):
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "kust"), x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(ca_common_name)
    ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
               .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
                                            encipher_only=False, decipher_only=False), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
               .sign(ca_key, hashes.SHA256()))
    os.makedirs(out_dir, mode=0o700, exist_ok=True)
    os.chmod(out_dir, 0o700)
    ca_path = os.path.join(out_dir, "ca.pem")
    _write_public(ca_path, ca_cert.public_bytes(serialization.Encoding.PEM))
    out = {"ca": (ca_path, "")}
    for nid, role in nodes.items():
        key = ec.generate_private_key(ec.SECP256R1())
        server = role == "coordinator"
        b = (x509.CertificateBuilder().subject_name(name(nid)).issuer_name(ca_name).public_key(key.public_key())
             .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
             .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
             .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                          data_encipherment=False, key_agreement=False, key_cert_sign=False, crl_sign=False,
                                          encipher_only=False, decipher_only=False), critical=True)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server
                                                  else [ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
             .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False))
        if server:
            b = b.add_extension(x509.SubjectAlternativeName(sans), critical=False)
        cert = b.sign(ca_key, hashes.SHA256())
        cert_path, key_path = os.path.join(out_dir, f"{nid}.pem"), os.path.join(out_dir, f"{nid}.key")
        _write_public(cert_path, cert.public_bytes(serialization.Encoding.PEM))
        _write_private(key_path, key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                                   serialization.NoEncryption()))
        out[nid] = (cert_path, key_path)
    _write_public(os.path.join(out_dir, "nodes.json"),
                  json.dumps({"format": CERTS_FORMAT, "nodes": dict(nodes), "hosts": list(hosts)}, indent=1).encode())
    return out


TLS_PATH = "transport/link/tls"
TLS_PROTOCOLS = ("tls", "quic")
_TLS_FILES = {"root_ca_certificate": "ca", "listen_certificate": "cert", "listen_private_key": "key",
              "connect_certificate": "cert", "connect_private_key": "key"}


def tls_fields(tls_dir: str, node_id: str) -> dict:
    """zenoh's ``transport/link/tls`` settings for node ``node_id`` from a directory made by
    ``make_certificates`` (``kust node --tls DIR``): the run's CA, the node's own certificate and key on
    both sides (listening and connecting), client certificates required (``enable_mtls``) and the
    listener's name checked against its certificate (``verify_name_on_connect``). Absolute paths."""
    d = os.path.abspath(tls_dir)
    cert, key = os.path.join(d, f"{node_id}.pem"), os.path.join(d, f"{node_id}.key")
    return {"root_ca_certificate": os.path.join(d, "ca.pem"), "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key, "enable_mtls": True, "verify_name_on_connect": True}


def tls_passthrough(zenoh_table: dict, where: str) -> dict:
    """The TLS fields of a node's ``[zenoh]`` table, whether written as ``"transport/link/tls" = {...}`` or
    as ``"transport/link/tls/<field>" = value``."""
    out = {}
    for k, v in (zenoh_table or {}).items():
        path = str(k).strip("/")
        if path == TLS_PATH:
            if not isinstance(v, dict):
                raise ValueError(f'{where}: [zenoh] "{TLS_PATH}": expected a table of zenoh TLS fields, got {v!r}')
            out.update(v)
        elif path.startswith(TLS_PATH + "/"):
            out[path[len(TLS_PATH) + 1:]] = v
    return out


def _check_tls_file(what: str, path, kind: str):
    """Load one TLS file (a CA bundle, a certificate, an unencrypted private key); raises ValueError with
    one line naming ``what`` (the setting) and the file. Returns the loaded object."""
    import datetime

    from cryptography import x509
    from cryptography.exceptions import UnsupportedAlgorithm
    from cryptography.hazmat.primitives import serialization

    if not isinstance(path, str) or not path:
        raise ValueError(f"{what}: expected a file name, got {path!r}")
    try:
        st = os.stat(path)
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise ValueError(f"{what}: cannot read {path}: {exc.strerror}") from None
    if kind == "key":
        if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ValueError(f"{what}: {path}: expected a private key readable by its owner only (chmod 600), "
                             f"got mode {stat.S_IMODE(st.st_mode):o}")
        try:
            return serialization.load_pem_private_key(data, password=None)
        except TypeError:
            raise ValueError(f"{what}: {path}: expected an unencrypted private key (zenoh cannot ask for a passphrase), "
                             "got an encrypted one") from None
        except (ValueError, UnsupportedAlgorithm):
            raise ValueError(f"{what}: {path}: expected a PEM private key, got something else") from None
    try:
        certs = x509.load_pem_x509_certificates(data)
    except ValueError:
        raise ValueError(f"{what}: {path}: expected a PEM certificate, got something else") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    for c in certs:
        if c.not_valid_after_utc < now:
            raise ValueError(f"{what}: {path}: the certificate {c.subject.rfc4514_string()} expired on {c.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    if kind == "cert" and _is_ca(certs[0]):
        raise ValueError(f"{what}: {path}: expected a node's certificate, got a CA certificate ({certs[0].subject.rfc4514_string()})")
    if kind == "ca" and not any(_is_ca(c) for c in certs):
        raise ValueError(f"{what}: {path}: expected a CA certificate, got {certs[0].subject.rfc4514_string()}, which is not one")
    return certs[0]


def _is_ca(cert) -> bool:
    from cryptography import x509

    try:
        return bool(cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca)
    except x509.ExtensionNotFound:
        return False


def check_tls(tls: dict, where: str, listen_tls: bool, connect_tls: bool) -> None:
    """Check a node's TLS fields before zenoh sees them: every file named is there, readable and of the
    right kind, each private key is 0600 and belongs to its certificate, certificates and keys come in
    pairs, a TLS listener has its certificate, a TLS connection its CA (else zenoh would trust the public
    web roots), and client certificates are checked against a CA. Raises ValueError with one line naming
    ``where`` and the setting."""
    from cryptography.hazmat.primitives import serialization

    for k, v in tls.items():
        if k in ("enable_mtls", "verify_name_on_connect", "close_link_on_expiration") and not isinstance(v, bool):
            raise ValueError(f"{where} {k}: expected true or false, got {v!r}")
    loaded = {k: _check_tls_file(f"{where} {k}", tls[k], kind) for k, kind in _TLS_FILES.items() if k in tls}
    for side in ("listen", "connect"):
        cert, key = f"{side}_certificate", f"{side}_private_key"
        if (cert in loaded) != (key in loaded):
            have, missing = (cert, key) if cert in loaded else (key, cert)
            raise ValueError(f"{where} {missing}: expected it with {have} ({tls[have]}), got none")
        if cert in loaded:
            pem = serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
            if loaded[cert].public_key().public_bytes(*pem) != loaded[key].public_key().public_bytes(*pem):
                raise ValueError(f"{where} {key}: {tls[key]} is not the private key of {tls[cert]}")
    if listen_tls and "listen_certificate" not in loaded:
        raise ValueError(f"{where} listen_certificate: expected listen_certificate and listen_private_key for a TLS "
                         "listener (docs/security.md), got none")
    if (connect_tls or tls.get("enable_mtls")) and "root_ca_certificate" not in loaded:
        raise ValueError(f"{where} root_ca_certificate: expected the run's CA (ca.pem of kust certs) to check "
                         "the other side's certificate, got none")


def check_node_tls(tls_dir: str, node_id: str, zenoh_table: dict, listen, connect, source: str) -> None:
    """The TLS part of a node's configuration (``config_from_args``): ``--tls DIR`` or the ``[zenoh]``
    TLS fields (not both); with ``--tls`` every endpoint must be ``tls/`` (a plain one would let a
    session in without a certificate). Raises ValueError with one line."""
    protos = {"listen": [str(e).split("/", 1)[0] for e in listen], "connect": [str(e).split("/", 1)[0] for e in connect]}
    passthrough = tls_passthrough(zenoh_table, source)
    if tls_dir:
        if passthrough:
            raise ValueError(f'--tls {tls_dir}: expected either --tls or [zenoh] "{TLS_PATH}" settings in {source}, got both')
        for side, ps in protos.items():
            for e, p in zip(listen if side == "listen" else connect, ps):
                if p not in TLS_PROTOCOLS:
                    raise ValueError(f"--{side} {e}: expected a tls/HOST:PORT endpoint with --tls (a plain endpoint "
                                     "lets sessions in without a certificate)")
        fields = tls_fields(tls_dir, node_id)
        for f in ("connect_certificate", "connect_private_key"):
            if not os.path.exists(fields[f]):
                raise ValueError(f"--tls {tls_dir}: no certificate for node {node_id!r} ({fields[f]} is not there; "
                                 "kust certs makes one per --node ID=ROLE, named by the node id)")
        side = "listen" if listen else "connect"  # the same files on both sides: named as the node uses them
        check_tls({k: v for k, v in fields.items() if not k.startswith(("listen_", "connect_")) or k.startswith(side)},
                  f"--tls {tls_dir}:", bool(listen), bool(connect))
        return
    listen_tls = any(p in TLS_PROTOCOLS for p in protos["listen"])
    connect_tls = any(p in TLS_PROTOCOLS for p in protos["connect"])
    if not passthrough:
        for side, eps in (("listen", listen), ("connect", connect)):
            for e in eps:
                if str(e).split("/", 1)[0] in TLS_PROTOCOLS:
                    raise ValueError(f"--{side} {e}: expected TLS keys for a {str(e).split('/', 1)[0]} endpoint (--tls DIR made by "
                                     f'kust certs, or [zenoh] "{TLS_PATH}" in the node config; docs/security.md), got none')
        return
    check_tls(passthrough, f'{source}: [zenoh] "{TLS_PATH}"', listen_tls, connect_tls)


def read_certs_index(tls_dir: str) -> dict:
    """``nodes.json`` of a directory made by ``make_certificates``: node id -> role."""
    path = os.path.join(tls_dir, "nodes.json")
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except OSError as exc:
        raise ValueError(f"--tls {tls_dir}: cannot read {path}: {exc.strerror}") from None
    except (json.JSONDecodeError, RecursionError):
        raise ValueError(f"--tls {tls_dir}: {path}: expected a {CERTS_FORMAT} JSON document") from None
    nodes = doc.get("nodes") if isinstance(doc, dict) and doc.get("format") == CERTS_FORMAT else None
    if not isinstance(nodes, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in nodes.items()):
        raise ValueError(f"--tls {tls_dir}: {path}: expected a {CERTS_FORMAT} JSON document with nodes: id -> role")
    return nodes


def tls_acl(run_id: str, nodes: dict) -> dict:
    """The access-control rules of a run with TLS client certificates and no passwords: one subject per
    node by its certificate's common name (its node id)."""
    return acl_config(run_id, {n: {"role": r} for n, r in nodes.items()}, by_user=False, by_cert=True)


def main(argv=None) -> int:
    """``python -m nodes.access --run ID --node coordinator=coordinator --node screener-1=screener ... --out DIR``:
    credentials for a run spread over machines (copy each node's file to its machine only)."""
    p = argparse.ArgumentParser(prog="python -m nodes.access", description=main.__doc__)
    p.add_argument("--run", required=True, help="run id")
    p.add_argument("--node", action="append", required=True, metavar="ID=ROLE", help="a node of the run (repeat)")
    p.add_argument("--out", required=True, metavar="DIR", help="where the 0600 files go")
    args = p.parse_args(argv)
    nodes = {}
    for item in args.node:
        nid, _, role = item.partition("=")
        if not nid or not role or ":" in nid:
            print(f"--node: expected ID=ROLE (no ':' in the id), got {item!r}", file=sys.stderr)
            return 2
        nodes[nid] = role
    if "coordinator" not in nodes.values():
        print("--node: expected one node with role coordinator", file=sys.stderr)
        return 2
    for path in write_auth_files(make_credentials(args.run, nodes), args.out).values():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
