"""Access control generated from the owner table, and the credential files (common/access.py): no Zenoh, except
one router that shows the rules hold on the wire."""

from __future__ import annotations

import json
import os
import time

import pytest
import zenoh

from quadscout.common import access
from quadscout.common import keys as K
from quadscout.common.bus import zenoh_config
from quadscout.common.config import ZenohParams, load_config

from ..conftest import free_port

SERVICES = ["sim", "sensors", "estimator", "navigation", "flight", "mapper", "metrics", "mission"]


def writes_of(acl: dict, role: str) -> set[str]:
    """The key expressions `role` may put on, from an ACL dict."""
    rules = {r["id"]: r for r in acl["rules"]}
    out: set[str] = set()
    for pol in acl["policies"]:
        if role in pol["subjects"]:
            for rid in pol["rules"]:
                r = rules[rid]
                if "put" in r["messages"] and "ingress" in r["flows"]:
                    out |= set(r["key_exprs"])
    return out


def test_each_service_may_write_only_the_keys_it_owns() -> None:
    acl = access.acl_config("uav1", SERVICES)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    k = K.Keys("uav1")
    assert writes_of(acl, "flight") == {k.data(K.CMD_VEL), k.data(K.CMD_ARM), k.data(K.FLIGHT_STATUS),
                                        k.heartbeat("flight"), k.progress("flight")}
    assert k.data(K.MISSION_COMMAND) in writes_of(acl, "mission")
    assert k.data(K.MISSION_COMMAND) in writes_of(acl, access.OPERATOR)
    assert writes_of(acl, access.OPERATOR) == {k.data(K.MISSION_COMMAND)}
    assert writes_of(acl, access.READER) == set()
    assert k.data("metrics/*") in writes_of(acl, "metrics")
    for topic, owner in K.PRODUCERS.items():  # every topic of the table: its owner, and no other service
        writers = {s for s in SERVICES if k.data(topic) in writes_of(acl, s)}
        assert writers == {owner}, topic
    assert all(k.data(t) in writes_of(acl, access.REPLAY) for t in K.PRODUCERS)


def test_a_stacks_own_producers_and_liveliness_tokens() -> None:
    acl = access.acl_config("v7", ["demo_talker", "demo_listener"], {"sensor/sonar": "demo_talker"})
    assert "quadscout/v7/sensor/sonar" in writes_of(acl, "demo_talker")
    alive = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["messages"] == ["liveliness_token"]}
    assert alive == {"demo_talker is alive": ["@quadscout/v7/node/demo_talker"],
                     "demo_listener is alive": ["@quadscout/v7/node/demo_listener"]}
    subjects = {s["id"]: s.get("usernames", []) for s in acl["subjects"]}  # the router certificate has a CN
    assert subjects[access.ROUTER] == [access.ROUTER] and "demo_listener" in subjects


def test_credentials_are_private_and_validated(tmp_path) -> None:
    folder = access.make_credentials(tmp_path / "creds", access.roles(SERVICES))
    assert oct(folder.stat().st_mode & 0o777) == "0o700"
    files = sorted(p.name for p in folder.iterdir())
    assert files == sorted([access.DICTIONARY, *(f"{r}.json" for r in access.roles(SERVICES))])
    assert all(oct((folder / f).stat().st_mode & 0o777) == "0o600" for f in files)
    user, pw = access.read_credential(access.credential_file(folder, "flight"))
    assert user == "flight" and len(pw) >= 24 and f"flight:{pw}" in (folder / access.DICTIONARY).read_text()
    other = access.make_credentials(tmp_path / "again", ["flight"])
    assert access.read_credential(other / "flight.json")[1] != pw  # a fresh set per stack


@pytest.mark.parametrize(("content", "error"), [
    (None, "no such credential file"),
    (b"", "not JSON"),
    (b"\x00\xff\xfe binary", "not JSON"),
    (b'{"user": "flight"', "not JSON"),  # truncated
    (b'{"user": "flight", "password": "x", "role": "admin"}', "expected"),  # unknown key
    (b'{"user": 3, "password": "x"}', "field 'user'"),  # wrong type
    (b'{"user": "flight", "password": ""}', "field 'password'"),  # out of range
    (b'{"user": "fl/ight", "password": "x"}', "field 'user'"),
    (b'{"user": "a", "password": "b:c"}', "field 'password'"),
    (b"[" * 5000, "bytes, not a credential file"),  # huge
])
def test_a_bad_credential_file_is_a_clear_error(tmp_path, content, error) -> None:
    path = tmp_path / "cred.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(access.CredentialError, match=error) as info:
        access.read_credential(path)
    assert str(path) in str(info.value)


def test_tools_find_a_running_stacks_credential_by_endpoint(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))
    folder = access.make_credentials(tmp_path / "creds", access.roles(["sim"]))
    ep = f"tcp/127.0.0.1:{free_port()}"
    assert access.find_credential(ep, "reader") is None
    entries = access.register([ep], folder)
    assert access.find_credential(ep, "reader") == folder / "reader.json"
    assert access.find_credential(ep.replace("127.0.0.1", "localhost"), "operator") == folder / "operator.json"
    assert access.find_credential(ep, "nobody") is None
    entries[0].write_text(json.dumps({"credentials_dir": str(folder), "pid": 2**22 + 12345}))
    assert access.find_credential(ep, "reader") is None  # its supervisor is gone: a stale entry
    access.unregister(entries)
    assert not entries[0].exists()
    assert oct(access.registry_dir().stat().st_mode & 0o777) == "0o700"


def test_on_the_wire_a_non_owner_cannot_put_reply_or_declare_a_token(tmp_path) -> None:
    folder = access.make_credentials(tmp_path / "creds", access.roles(["flight", "navigation"]))
    ep = f"tcp/127.0.0.1:{free_port()}"
    z = ZenohParams(connect=[ep])
    router = zenoh.open(zenoh_config(z, mode="router", connect=[], listen=[ep],
                                     access=access.acl_config("uav1", ["flight", "navigation"]),
                                     dictionary=str(folder / access.DICTIONARY)))
    sessions = []
    try:
        def client(role: str) -> zenoh.Session:
            s = zenoh.open(zenoh_config(z, mode="client", credential=str(folder / f"{role}.json")))
            sessions.append(s)
            return s

        flight, nav, reader = client("flight"), client("navigation"), client("reader")
        got, live = [], []
        reader.declare_subscriber("quadscout/uav1/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        reader.liveliness().declare_subscriber("@quadscout/uav1/node/*", lambda s: live.append(str(s.key_expr)),
                                               history=True)
        nav_token = nav.liveliness().declare_token("@quadscout/uav1/node/flight")  # a forged presence
        flight_token = flight.liveliness().declare_token("@quadscout/uav1/node/flight")
        nav_q = nav.declare_queryable("quadscout/uav1/cmd/arm", lambda q: q.reply(q.key_expr, b"forged"))
        time.sleep(0.5)
        flight.put("quadscout/uav1/cmd/arm", b"flight's")
        nav.put("quadscout/uav1/cmd/arm", b"navigation's")
        nav.put("quadscout/uav1/nav/goal", b"navigation's own")
        deadline = time.monotonic() + 5
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert sorted(got) == [("quadscout/uav1/cmd/arm", b"flight's"), ("quadscout/uav1/nav/goal", b"navigation's own")]
        assert live == ["@quadscout/uav1/node/flight"]  # one token: flight's, not navigation's forgery
        replies = [r.ok.payload.to_bytes() for r in reader.get("quadscout/uav1/cmd/arm", timeout=2.0) if r.ok]
        assert replies == []  # navigation's queryable for a key it does not own never hears the query
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(z, mode="client"))
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({"user": "flight", "password": "guess"}))
        os.chmod(bad, 0o600)
        with pytest.raises(zenoh.ZError):
            zenoh.open(zenoh_config(z, mode="client", credential=str(bad)))
        del nav_token, flight_token, nav_q
    finally:
        for s in sessions:
            s.close()
        router.close()


def test_the_standalone_router_requires_the_stacks_credentials(tmp_path) -> None:
    from quadscout.cli import main

    assert main(["router", "--listen", f"tcp/127.0.0.1:{free_port()}"]) == 2  # no credentials_dir: refused
    cfg = load_config(None, check_services=False)
    assert cfg.zenoh.auth
