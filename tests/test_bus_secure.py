"""The secure profile: mTLS + user/password + access control, with real sessions on loopback."""

import json
import time

import pytest
from busutil import Hub

from hoid_fsim.bus.secure import _write_cert, _write_key, generate, make_ca, make_leaf
from hoid_fsim.bus.session import BusError, open_session
from hoid_fsim.nodes.stack import free_port, run_stack

pytestmark = pytest.mark.bus  # real zenoh sessions and node processes on 127.0.0.1


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure")
    port = free_port()
    files = generate(d, port=port)
    hub = Hub(port=port, config=str(files["hub"]))
    yield d, port, files
    hub.stop()


_N = [0]


def _client_cfg(files, role, d, **changes):
    cfg = json.loads(files[role].read_text())
    cfg["connect"]["timeout_ms"] = 2000  # a rejected client gives up sooner
    for path, v in changes.items():
        node = cfg
        *head, last = path.split("/")
        for h in head:
            node = node[h]
        if v is None:
            node.pop(last, None)
        else:
            node[last] = v
    _N[0] += 1
    p = d / f"variant-{_N[0]}.json5"
    p.write_text(json.dumps(cfg))
    return p


def _opens(cfg) -> bool:
    try:
        s = open_session(config_file=cfg)
    except BusError:
        return False
    s.close()
    return True


def test_valid_role_connects(profile, tmp_path):
    d, port, files = profile
    assert _opens(files["monitor"])
    assert _opens(_client_cfg(files, "pilot", tmp_path))  # the variants' 2 s timeout is enough


@pytest.mark.slow
def test_rejects_peer_without_certificate_or_with_a_foreign_one(profile, tmp_path):
    d, port, files = profile
    no_cert = _client_cfg(
        files,
        "pilot",
        tmp_path,
        **{"transport/link/tls/connect_certificate": None, "transport/link/tls/connect_private_key": None},
    )
    assert not _opens(no_cert)
    ca_key, ca_cert = make_ca("rogue CA")  # a well-formed certificate, from the wrong authority
    k, c = make_leaf(ca_key, ca_cert, "pilot")
    _write_key(tmp_path / "rogue.key", k)
    _write_cert(tmp_path / "rogue.pem", c)
    rogue = _client_cfg(
        files,
        "pilot",
        tmp_path,
        **{
            "transport/link/tls/connect_certificate": str(tmp_path / "rogue.pem"),
            "transport/link/tls/connect_private_key": str(tmp_path / "rogue.key"),
        },
    )
    assert not _opens(rogue)
    plain = _client_cfg(files, "pilot", tmp_path, **{"connect/endpoints": [f"tcp/127.0.0.1:{port}"]})
    assert not _opens(plain)  # no TLS at all


@pytest.mark.slow
def test_rejects_wrong_or_missing_password(profile, tmp_path):
    d, port, files = profile
    assert not _opens(_client_cfg(files, "pilot", tmp_path, **{"transport/auth/usrpwd/password": "guess"}))
    assert not _opens(_client_cfg(files, "pilot", tmp_path, **{"transport/auth": None}))


def test_acl_pilot_may_publish_its_stick_but_not_an_estimate(profile):
    d, port, files = profile
    rec = open_session(config_file=files["recorder"])
    pil = open_session(config_file=files["pilot"])
    mon = open_session(config_file=files["monitor"])
    got = []
    try:
        rec.declare_subscriber("hoid/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        time.sleep(0.5)
        pil.put("hoid/s1/stick", b"stick")
        pil.put("hoid/s1/estimate", b"forged estimate")
        pil.put("hoid/s1/alert", b"forged alert")
        mon.put("hoid/s1/estimate", b"real estimate")
        mon.put("hoid/s1/stick", b"forged stick")
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline and len(got) < 2:
            time.sleep(0.05)
        time.sleep(0.3)
    finally:
        for s in (rec, pil, mon):
            s.close()
    assert sorted(got) == [("hoid/s1/estimate", b"real estimate"), ("hoid/s1/stick", b"stick")]


@pytest.mark.slow
def test_stack_runs_on_the_secure_profile(profile, tmp_path):
    d, port, files = profile
    # the module's hub is already on the port: the stack brings its own, so use a fresh profile
    d2 = tmp_path / "profile"
    generate(d2, port=free_port())
    summ = run_stack("tv12f-t5", tmp_path / "run", engine="native", config_dir=d2, log=lambda m: None)
    assert summ["end"]["reason"] == "complete"
    assert summ["detections"].get("CUSUM") is not None
    assert summ["monitor_status"]["accepted"] == summ["sim"]["samples"]
