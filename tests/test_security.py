"""A secured deployment: user/password authentication, TLS on loopback, access control.

``qpik serve --config`` takes a zenoh config file and passes it to zenoh as
it is, so qpik's security is zenoh's: the tests prove that the installed
zenoh build enforces it on a real worker. Every secret is made here, in the
test's temporary folder (passwords from :mod:`secrets`, a throwaway CA and
certificate from ``openssl``), and never reaches a log.

* Authentication: the worker listens on TLS and checks user/password against
  its dictionary file. A client with a valid user and password gets answers;
  one without credentials, with a wrong password, or without the CA gets no
  answer (its session opens, zenoh refuses the link, so no worker is ever
  known) and the Python client raises ``DeadlineExceeded``.
* TLS: a plain TCP client on the TLS port gets nothing either.
* Mutual TLS (``enable_mtls``): the worker answers a client presenting a
  certificate of its CA; one with no certificate, or a certificate of another
  CA, gets no link; an access-control subject by certificate common name
  (``cert_common_names``) denies ``step`` to the ``viewer`` certificate.
* Access control: a rule denying ``query`` on ``qpik/*/step/**`` to the
  user ``alice`` is honoured (her ``step`` gets no answer on the shared key
  nor on any worker's own key, her ``fk`` works) while ``bob`` keeps ``step``;
  a rule on ``qpik/*/step`` alone misses the workers' own keys (shown, so that
  the warning in ``docs/operations.md`` stays true).
  A second worker runs the default-deny variant, where what is allowed must be
  listed, declarations and liveliness included.
"""

from __future__ import annotations

import json
import secrets
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from qpik.robots import load
from qpik.service import Client
from qpik.solvers import DeadlineExceeded
from service_helpers import WorkerProcess, free_port, start_worker, stop_worker

POSTURE = {"type": "posture", "target": [0.0] * 7}

#: zenoh ACL message kinds a worker and its clients exchange (for default-deny rules).
SERVICE_MESSAGES = [
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


@dataclass(frozen=True)
class Pki:
    ca: Path
    key: Path
    certificate: Path


def openssl(folder: Path, *args: str) -> None:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: cannot make a throwaway CA for the TLS test")
    subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=folder)


EC = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]


def make_ca(folder: Path, name: str) -> Path:
    """A throwaway CA ``name.pem`` (key ``name-key.pem``), valid 1 day."""
    openssl(folder, "req", "-x509", *EC, "-keyout", f"{name}-key.pem", "-out", f"{name}.pem",
            "-days", "1", "-subj", f"/CN=qpik test CA {name}")  # fmt: skip
    return folder / f"{name}.pem"


def issue(folder: Path, ca: Path, name: str) -> tuple[Path, Path]:
    """A key and a certificate with common name ``name`` (and SANs localhost, 127.0.0.1),
    signed by ``ca``, good for a server and a client; returns (key, certificate)."""
    openssl(folder, "req", *EC, "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
            "-subj", f"/CN={name}")  # fmt: skip
    (folder / "extensions.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
    )
    openssl(folder, "x509", "-req", "-in", f"{name}.csr", "-CA", ca.name,
            "-CAkey", ca.name.replace(".pem", "-key.pem"), "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "1", "-extfile", "extensions.cnf")  # fmt: skip
    return folder / f"{name}-key.pem", folder / f"{name}.pem"


def make_pki(folder: Path) -> Pki:
    """A throwaway CA and a certificate for ``localhost`` / 127.0.0.1 signed by it (1 day)."""
    ca = make_ca(folder, "ca")
    key, certificate = issue(folder, ca, "localhost")
    return Pki(ca, key, certificate)


def acl(rules: list[dict], subjects: list[dict], policies: list[dict], default: str) -> dict:
    return {
        "enabled": True,
        "default_permission": default,
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def deny_queries(rule: str, keys: str) -> dict:
    """An ACL rule ``rule`` denying queries on ``keys``, both ways."""
    return {
        "id": rule,
        "permission": "deny",
        "flows": ["ingress", "egress"],
        "messages": ["query"],
        "key_exprs": [keys],
    }


#: Deny ``alice`` any query on ``step``: the shared key and every worker's own key
#: (``**`` matches no chunk or more). ``carol``'s rule names ``qpik/*/step`` alone, which
#: leaves the workers' own keys ``qpik/<robot>/step/<zid>`` open: docs/operations.md warns.
DENY_STEP = acl(
    rules=[
        deny_queries("no-step", "qpik/*/step/**"),
        deny_queries("no-shared-step", "qpik/*/step"),
    ],
    subjects=[{"id": "alice", "usernames": ["alice"]}, {"id": "carol", "usernames": ["carol"]}],
    policies=[
        {"rules": ["no-step"], "subjects": ["alice"]},
        {"rules": ["no-shared-step"], "subjects": ["carol"]},
    ],
    default="allow",
)


def client_config(
    endpoint: str, user: str | None, password: str | None, ca: Path | None
) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if user is not None:
        config.insert_json5(
            "transport/auth/usrpwd", json.dumps({"user": user, "password": password})
        )
    if ca is not None:
        config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return config


@dataclass
class Deployment:
    worker: WorkerProcess
    endpoint: str
    passwords: dict[str, str]
    pki: Pki | None
    folder: Path

    def config(
        self, user: str | None, password: str | None = None, ca: bool = True
    ) -> zenoh.Config:
        if user is not None and password is None:
            password = self.passwords[user]
        ca_file = self.pki.ca if ca and self.pki is not None else None
        return client_config(self.endpoint, user, password, ca_file)

    def secrets(self) -> list[str]:
        return list(self.passwords.values())


def worker_config_file(folder: Path, transport: dict, access_control: dict) -> Path:
    """Write the worker's zenoh config (peer, no multicast) to ``folder/worker.json5``."""
    config = {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}},
        "transport": transport,
        "access_control": access_control,
    }
    path = folder / "worker.json5"
    path.write_text(json.dumps(config, indent=2))
    path.chmod(0o600)
    return path


def listening_tls(ca: Path, key: Path, certificate: Path, **options: bool) -> dict:
    """The worker's ``transport.link`` for TLS with its certificate (and ``options``)."""
    return {
        "tls": {
            "root_ca_certificate": str(ca),
            "listen_private_key": str(key),
            "listen_certificate": str(certificate),
            **options,
        }
    }


def deploy(folder: Path, access_control: dict, users: list[str], tls: bool) -> Deployment:
    """A worker checking user/password (listening on TLS), with an ACL, from its config file."""
    passwords = {user: secrets.token_urlsafe(16) for user in [*users, "worker"]}
    dictionary = folder / "credentials.txt"
    dictionary.write_text("".join(f"{user}:{password}\n" for user, password in passwords.items()))
    dictionary.chmod(0o600)
    transport: dict = {
        "auth": {
            "usrpwd": {
                "user": "worker",
                "password": passwords["worker"],
                "dictionary_file": str(dictionary),
            }
        }
    }
    pki = None
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    if tls:
        pki = make_pki(folder)
        transport["link"] = listening_tls(pki.ca, pki.key, pki.certificate)
        endpoint = f"tls/localhost:{free_port()}"
    path = worker_config_file(folder, transport, access_control)
    probe = client_config(endpoint, users[-1], passwords[users[-1]], pki.ca if pki else None)
    worker = start_worker(
        folder, "--robot", "panda", "--config", str(path), endpoint=endpoint, probe=probe
    )
    return Deployment(worker, endpoint, passwords, pki, folder)


@pytest.fixture(scope="module")
def secured(tmp_path_factory) -> Iterator[Deployment]:
    deployment = deploy(
        tmp_path_factory.mktemp("secured"), DENY_STEP, ["alice", "carol", "bob"], tls=True
    )
    yield deployment
    stop_worker(deployment.worker)


def answers(config: zenoh.Config, denied: tuple[str, ...] = ()) -> dict[str, object]:
    """What a client with ``config`` gets from fk and step: a value or the exception's class.

    A call expected to be ``denied`` waits 1 s for an answer (zenoh refuses a bad handshake
    at once; the margin is for a loaded machine); the others up to 10 s.
    """
    robot = load("panda")
    got: dict[str, object] = {}
    with Client(config=config) as client:
        for name, call in (
            ("fk", lambda: client.fk("panda", np.zeros(7))),
            ("step", lambda: client.step("panda", robot.middle(), [POSTURE], 0.01).velocity),
        ):
            client.timeout = 1.0 if name in denied else 10.0
            try:
                got[name] = call()
            except Exception as exc:  # what the caller sees, asserted on below
                got[name] = type(exc)
        got["workers"] = dict(client.directory.workers()) if client.directory else {}
    return got


def sees_worker(session: zenoh.Session, zid: str) -> None:
    """Wait until ``session`` sees the worker's token: its link is up (so a silence after it
    is a denial, not a slow handshake)."""
    deadline = time.monotonic() + 10.0
    while not list(session.liveliness().get(f"qpik/@workers/{zid}", timeout=1.0)):
        assert time.monotonic() < deadline, "the worker's token never showed"
        time.sleep(0.05)


def test_a_client_with_the_credentials_gets_answers(secured):
    got = answers(secured.config("bob"))
    np.testing.assert_allclose(got["fk"], load("panda").fk(np.zeros(7)), atol=1e-12)
    assert isinstance(got["step"], np.ndarray) and got["step"].shape == (7,)
    assert got["workers"] == {secured.worker.zid: ("panda",)}


@pytest.mark.parametrize(
    ("user", "password", "ca"),
    [
        (None, None, True),  # no credentials
        ("bob", "not-the-password", True),  # a wrong password
        ("mallory", "anything", True),  # not in the dictionary
        ("bob", None, False),  # the right password, but no CA to trust the worker's certificate
    ],
)
def test_a_client_without_valid_credentials_gets_no_answer(secured, user, password, ca):
    start = time.monotonic()
    got = answers(secured.config(user, password, ca=ca), denied=("fk", "step"))
    assert got == {"fk": DeadlineExceeded, "step": DeadlineExceeded, "workers": {}}
    assert time.monotonic() - start < 10.0


def test_plain_tcp_on_the_tls_port_gets_nothing(secured):
    port = secured.endpoint.rsplit(":", 1)[1]
    config = client_config(f"tcp/127.0.0.1:{port}", "bob", secured.passwords["bob"], None)
    with zenoh.open(config) as session:
        time.sleep(0.5)
        assert list(session.liveliness().get("qpik/@workers/**", timeout=1.0)) == []
        assert list(session.get("qpik/panda/info", timeout=1.0)) == []


def test_access_control_denies_step_to_alice_only(secured):
    alice = answers(secured.config("alice"), denied=("step",))
    np.testing.assert_allclose(alice["fk"], load("panda").fk(np.zeros(7)), atol=1e-12)
    assert alice["step"] is DeadlineExceeded
    # Neither the shared key nor the worker's own key lets her through.
    body = json.dumps({"q": [0.0] * 7, "dt": 0.01, "tasks": [POSTURE]}).encode()
    with zenoh.open(secured.config("alice")) as session:
        sees_worker(session, secured.worker.zid)
        for key in ("qpik/panda/step", f"qpik/panda/step/{secured.worker.zid}"):
            assert list(session.get(key, payload=body, timeout=1.0)) == [], key
        fk = list(session.get("qpik/panda/fk", payload=b'{"q": [0, 0, 0, 0, 0, 0, 0]}'))
        assert len(fk) == 1 and fk[0].ok is not None
    bob = answers(secured.config("bob"))
    assert isinstance(bob["step"], np.ndarray)


def test_a_rule_on_the_shared_key_alone_leaves_the_worker_keys_open(secured):
    body = json.dumps({"q": [0.0] * 7, "dt": 0.01, "tasks": [POSTURE]}).encode()
    with zenoh.open(secured.config("carol")) as session:
        sees_worker(session, secured.worker.zid)
        assert list(session.get("qpik/panda/step", payload=body, timeout=1.0)) == []
        own = list(session.get(f"qpik/panda/step/{secured.worker.zid}", payload=body))
        assert len(own) == 1 and own[0].ok is not None  # why rules must end in /**


def test_no_secret_reaches_a_log(secured, caplog):
    with caplog.at_level("DEBUG"):
        answers(secured.config("bob"))
        answers(secured.config("bob", "not-the-password"), denied=("fk", "step"))
    logs = secured.worker.log_text() + caplog.text
    for secret in secured.secrets():
        assert secret not in logs
    assert "credentials.txt" not in logs and "key.pem" not in logs


@pytest.fixture(scope="module")
def default_deny(tmp_path_factory) -> Iterator[Deployment]:
    def allow(rule: str, keys: str) -> dict:
        return {
            "id": rule,
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": SERVICE_MESSAGES,
            "key_exprs": [keys, "qpik/@workers/**"],  # the tokens' @ chunk: only literally
        }

    rules = acl(
        rules=[allow("serve", "qpik/**"), allow("fk-only", "qpik/*/fk/**")],
        subjects=[
            {"id": "operators", "usernames": ["operator", "worker"]},
            {"id": "viewers", "usernames": ["viewer"]},
        ],
        policies=[
            {"rules": ["serve"], "subjects": ["operators"]},
            {"rules": ["fk-only"], "subjects": ["viewers"]},
        ],
        default="deny",
    )
    deployment = deploy(
        tmp_path_factory.mktemp("deny"), rules, ["viewer", "stranger", "operator"], tls=False
    )
    yield deployment
    stop_worker(deployment.worker)


def test_default_deny_allows_only_what_is_listed(default_deny):
    operator = answers(default_deny.config("operator"))
    assert isinstance(operator["step"], np.ndarray)
    viewer = answers(default_deny.config("viewer"), denied=("step",))
    np.testing.assert_allclose(viewer["fk"], load("panda").fk(np.zeros(7)), atol=1e-12)
    assert viewer["step"] is DeadlineExceeded
    # Authenticated but in no subject: nothing is allowed, not even seeing the worker.
    stranger = answers(default_deny.config("stranger"), denied=("fk", "step"))
    assert stranger == {"fk": DeadlineExceeded, "step": DeadlineExceeded, "workers": {}}


# -- mutual TLS: the worker checks the client's certificate -------------------------------------


def mtls_config(endpoint: str, folder: Path, name: str | None, ca: str = "ca") -> zenoh.Config:
    """A client trusting ``ca``, presenting the certificate ``name`` (None: none)."""
    config = client_config(endpoint, None, None, folder / f"{ca}.pem")
    if name is not None:
        key, certificate = folder / f"{name}-key.pem", folder / f"{name}.pem"
        config.insert_json5("transport/link/tls/enable_mtls", "true")
        config.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(key)))
        config.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(certificate)))
    return config


@dataclass
class MutualTls:
    worker: WorkerProcess
    endpoint: str
    folder: Path

    def config(self, name: str | None) -> zenoh.Config:
        return mtls_config(self.endpoint, self.folder, name)


#: Deny ``step`` to the holder of the certificate with common name ``viewer``.
DENY_STEP_BY_CERTIFICATE = acl(
    rules=[deny_queries("no-step", "qpik/*/step/**")],
    subjects=[{"id": "viewer", "cert_common_names": ["viewer"]}],
    policies=[{"rules": ["no-step"], "subjects": ["viewer"]}],
    default="allow",
)


@pytest.fixture(scope="module")
def mutual_tls(tmp_path_factory) -> Iterator[MutualTls]:
    """A worker on TLS with ``enable_mtls``: only certificates of its CA get a link."""
    folder = tmp_path_factory.mktemp("mtls")
    ca = make_ca(folder, "ca")
    key, certificate = issue(folder, ca, "localhost")
    for name in ("operator", "viewer"):
        issue(folder, ca, name)
    issue(folder, make_ca(folder, "other"), "intruder")  # a certificate of another CA
    link = listening_tls(ca, key, certificate, enable_mtls=True)
    path = worker_config_file(folder, {"link": link}, DENY_STEP_BY_CERTIFICATE)
    endpoint = f"tls/localhost:{free_port()}"
    probe = mtls_config(endpoint, folder, "operator")
    worker = start_worker(
        folder, "--robot", "panda", "--config", str(path), endpoint=endpoint, probe=probe
    )
    deployment = MutualTls(worker, endpoint, folder)
    yield deployment
    stop_worker(deployment.worker)


def test_mutual_tls_answers_a_client_certificate_of_its_ca(mutual_tls):
    got = answers(mutual_tls.config("operator"))
    np.testing.assert_allclose(got["fk"], load("panda").fk(np.zeros(7)), atol=1e-12)
    assert isinstance(got["step"], np.ndarray) and got["step"].shape == (7,)
    assert got["workers"] == {mutual_tls.worker.zid: ("panda",)}


@pytest.mark.parametrize(
    "name", [None, "intruder"], ids=["no client certificate", "a certificate of another CA"]
)
def test_mutual_tls_refuses_a_client_without_a_certificate_of_its_ca(mutual_tls, name):
    got = answers(mutual_tls.config(name), denied=("fk", "step"))
    assert got == {"fk": DeadlineExceeded, "step": DeadlineExceeded, "workers": {}}


def test_access_control_by_certificate_common_name(mutual_tls):
    viewer = answers(mutual_tls.config("viewer"), denied=("step",))
    np.testing.assert_allclose(viewer["fk"], load("panda").fk(np.zeros(7)), atol=1e-12)
    assert viewer["step"] is DeadlineExceeded
    assert isinstance(answers(mutual_tls.config("operator"))["step"], np.ndarray)
