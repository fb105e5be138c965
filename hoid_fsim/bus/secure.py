"""The secure profile: TLS with client certificates (mTLS), user / password, and access control.

``hoid-fsim secure-profile DIR`` writes, for a hub on ``tls/127.0.0.1:PORT``:

- ``ca.pem`` (a local certificate authority; its key ``ca.key`` signs the others), ``hub.pem`` /
  ``hub.key`` (SAN 127.0.0.1 and localhost), and ``ROLE.pem`` / ``ROLE.key`` per role with the
  role as the certificate's common name;
- ``users.txt`` (the hub's user:password dictionary; a random password per role);
- ``hub.json5`` (router: TLS listener only, mTLS required, passwords checked, access control) and
  ``ROLE.json5`` for each role (client: CA, its certificate and key, its user and password).

Access control on the hub (``default_permission: deny``): every role may subscribe to and receive
everything under ``hoid/**`` (reading is not the threat), but may *publish* only its own keys:

=========  ===========================================================
role       may put / declare
=========  ===========================================================
sim        ``hoid/*/display``, ``hoid/*/loop``, ``hoid/*/event``
pilot      ``hoid/*/stick``       (a human's display node uses ``display``)
display    ``hoid/*/stick``
monitor    ``hoid/*/estimate``, ``hoid/*/alert``, the ``monitor/status`` queryable
recorder   nothing but its liveliness token
bridge     nothing but its liveliness token
station    nothing but its liveliness token
stack      nothing (it only queries the monitor's status)
=========  ===========================================================

Each role may also declare its own liveliness token ``hoid/*/node/ROLE``. Keys and passwords are
written with mode 0600. Regenerate the folder to rotate everything.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import json
import os
import secrets
from pathlib import Path

ROLES = ("sim", "pilot", "display", "monitor", "recorder", "bridge", "station", "stack")
WRITES = {
    "sim": ["hoid/*/display", "hoid/*/loop", "hoid/*/event"],
    "pilot": ["hoid/*/stick"],
    "display": ["hoid/*/stick"],
    "monitor": ["hoid/*/estimate", "hoid/*/alert"],
}
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query"]
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "hoid-fsim"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _write_key(path: Path, key) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    os.chmod(path, 0o600)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def make_ca(cn: str = "hoid-fsim local CA", days: int = 365):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    key = _key()
    now = _dt.datetime.now(_dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _dt.timedelta(minutes=5))
        .not_valid_after(now + _dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_leaf(ca_key, ca_cert, cn: str, server: bool = False, days: int = 365):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = _key()
    now = _dt.datetime.now(_dt.UTC)
    sans: list[x509.GeneralName] = [x509.DNSName(cn)]
    if server:
        sans += [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _dt.timedelta(minutes=5))
        .not_valid_after(now + _dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def acl() -> dict:
    rules = [
        {
            "id": "read",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": READ_MESSAGES,
            "key_exprs": ["hoid/**"],
        },
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ALL_MESSAGES,
            "key_exprs": ["hoid/**"],
        },
    ]
    policies = [{"id": "everyone-reads", "rules": ["read", "deliver"], "subjects": list(ROLES)}]
    for role in ROLES:
        own = [f"{role}-token"]
        if role in WRITES:
            own.append(f"{role}-writes")
            rules.append(
                {
                    "id": own[-1],
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put", "delete"],
                    "key_exprs": WRITES[role],
                }
            )
        rules.append(
            {
                "id": own[0],
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["liveliness_token"],
                "key_exprs": [f"hoid/*/node/{role}"],
            }
        )
        if role == "monitor":
            rules.append(
                {
                    "id": "monitor-status",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["declare_queryable", "reply"],
                    "key_exprs": ["hoid/*/monitor/status"],
                }
            )
            own.append("monitor-status")
        policies.append({"id": f"{role}-policy", "rules": own, "subjects": [role]})
    subjects = [{"id": r, "cert_common_names": [r], "usernames": [r]} for r in ROLES]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def generate(folder: str | Path, port: int = 7448, roles=ROLES) -> dict[str, Path]:
    """Write the whole profile into ``folder``; returns the config file per role (and 'hub')."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    ca_key, ca_cert = make_ca()
    _write_key(d / "ca.key", ca_key)
    _write_cert(d / "ca.pem", ca_cert)
    hk, hc = make_leaf(ca_key, ca_cert, "hub", server=True)
    _write_key(d / "hub.key", hk)
    _write_cert(d / "hub.pem", hc)
    passwords = {r: secrets.token_urlsafe(18) for r in roles}
    users = d / "users.txt"
    users.write_text("".join(f"{r}:{pw}\n" for r, pw in passwords.items()))
    os.chmod(users, 0o600)
    endpoint = f"tls/127.0.0.1:{port}"
    out = {}
    hub = {
        "mode": "router",
        "listen": {"endpoints": [endpoint]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": str(d / "ca.pem"),
                    "listen_certificate": str(d / "hub.pem"),
                    "listen_private_key": str(d / "hub.key"),
                    "enable_mtls": True,
                }
            },
            "auth": {"usrpwd": {"dictionary_file": str(users)}},
        },
        "access_control": acl(),
    }
    out["hub"] = d / "hub.json5"
    out["hub"].write_text(json.dumps(hub, indent=2) + "\n")
    for r in roles:
        k, c = make_leaf(ca_key, ca_cert, r)
        _write_key(d / f"{r}.key", k)
        _write_cert(d / f"{r}.pem", c)
        cfg = {
            "mode": "client",
            "connect": {"endpoints": [endpoint], "timeout_ms": 10000},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {
                    "tls": {
                        "root_ca_certificate": str(d / "ca.pem"),
                        "connect_certificate": str(d / f"{r}.pem"),
                        "connect_private_key": str(d / f"{r}.key"),
                        "enable_mtls": True,
                    }
                },
                "auth": {"usrpwd": {"user": r, "password": passwords[r]}},
            },
        }
        out[r] = d / f"{r}.json5"
        out[r].write_text(json.dumps(cfg, indent=2) + "\n")
        os.chmod(out[r], 0o600)
    return out
