"""``hoid-fsim secure-profile``: certificates, passwords and configs per role."""

from __future__ import annotations


def add(sub) -> None:
    sp = sub.add_parser(
        "secure-profile",
        help="write TLS certificates, passwords, ACL and zenoh "
        "configs for a secure bus (one --config file per role)",
    )
    sp.add_argument("folder", help="where to write the CA, certificates, passwords, ACL and configs")
    sp.add_argument("--port", type=int, default=7448, help="the hub's TLS port (default 7448)")
    sp.set_defaults(func=main)


def main(a) -> int:
    from ..bus.secure import generate

    files = generate(a.folder, port=a.port)
    print(f"secure profile for a hub on tls/127.0.0.1:{a.port} in {a.folder}:")
    for role, f in files.items():
        print(f"  {role:9s} --config {f}")
    print("keys and passwords are mode 0600; keep the folder private")
    return 0
