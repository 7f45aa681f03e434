"""Who may write what on the bus: credentials, and the router's access control generated from the owner table.

Every process authenticates to the router with a user name and password (Zenoh's usrpwd; over `tls/` endpoints
also with the link's certificates, common/bus.py). The roles:

- each service of the stack: it may publish (put, and answer queries for) only the keys it owns — the topics
  keys.PRODUCERS (or the stack's `producers`) gives it, its own status/<name> and sync/<name>, metrics/* for
  metrics — and declare only its own liveliness token;
- `operator`: mission/command, beside the mission (`quadscout pub`: an operator may land the vehicle);
- `replay`: every data key (`quadscout replay` stands in for the recorded producers; give it only to a replay
  stack);
- `reader`: reads everything, writes nothing (echo, hz, list, record, view, explore's progress);
- `router`: another router of the same stack (a stack split over hosts: the link carries everyone's messages,
  each router having checked its own clients).

Everyone authenticated may subscribe, query and watch liveliness on the vehicle's keys; what the router sends
out (egress) is not restricted. An unauthenticated client is refused at connection. The supervisor makes a
fresh set of credentials per stack (`make_credentials`: files readable only by its user) and registers them by
router endpoint, so the tools of the same user find theirs (`find_credential`). docs/security.md.

Pure apart from the files: the ACL is a dict for Zenoh's `access_control` config.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import tempfile
from pathlib import Path
from typing import Any

from quadscout.common import keys as K

OPERATOR, REPLAY, READER, ROUTER = "operator", "replay", "reader", "router"
# The common name of the routers' TLS certificate (quadscout credentials --tls). A router that joins another
# authenticates with the `router` credential, but the one it joins does not authenticate back with a password:
# on a TLS link each router knows the other by this certificate, made by the stack's own CA.
ROUTER_CERT_CN = "quadscout-router"
TOOL_ROLES = (OPERATOR, REPLAY, READER, ROUTER)
DICTIONARY = "passwords"  # the router's usrpwd dictionary: "user:password" per line
CREDENTIAL_SUFFIX = ".json"

_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_WRITE = ["put", "delete", "declare_queryable", "reply"]
_ALL = [*_READ, *_WRITE, "liveliness_token"]


class CredentialError(ValueError):
    """A credential file or folder that cannot be used; the message names the file and what is wrong."""


# --- what each role owns ---------------------------------------------------------------------------------


def owned_topics(role: str, services: list[str], producers: dict[str, str]) -> list[str]:
    """The topics `role` may publish (sorted): its own from the owner table, and what the tool roles may."""
    table = {**K.PRODUCERS, **producers}
    if role == REPLAY:
        return sorted(table)
    own = {t for t, p in table.items() if p == role}
    if role == OPERATOR:
        own.add(K.MISSION_COMMAND)
    return sorted(own)


def owned_keys(role: str, vehicle: str, services: list[str], producers: dict[str, str]) -> list[str]:
    """The key expressions `role` may put on and answer queries for."""
    k = K.Keys(vehicle)
    exprs = [k.data(t) for t in owned_topics(role, services, producers)]
    if role in services:
        exprs += [k.heartbeat(role), k.progress(role)]
        if role == "metrics":
            exprs.append(k.data("metrics/*"))
    if role == REPLAY:  # it replays every producer's messages, their progress reports and heartbeats included
        exprs += [k.data("metrics/*"), k.prefix + f"{K.SYNC_GROUP}/*", k.prefix + f"{K.STATUS_GROUP}/*"]
    return sorted(set(exprs))


def roles(services: list[str]) -> list[str]:
    """Every role of a stack of `services`: the services, then the tool roles."""
    return [*dict.fromkeys(services), *TOOL_ROLES]


def acl_config(vehicle: str, services: list[str], producers: dict[str, str] | None = None) -> dict[str, Any]:
    """Zenoh's `access_control` section for a router of this stack (default deny)."""
    k = K.Keys(vehicle)
    producers = producers or {}
    everything = [k.all_data(), f"@{K.ROOT}/{vehicle}/**"]
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress"], "messages": _READ, "key_exprs": everything},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": _ALL, "key_exprs": everything},
        {"id": "link", "permission": "allow", "flows": ["ingress"], "messages": _ALL, "key_exprs": everything},
    ]
    subjects = [{"id": r, "usernames": [r]} for r in roles(services)]
    subjects.append({"id": "router certificate", "cert_common_names": [ROUTER_CERT_CN]})
    policies: list[dict[str, Any]] = [
        {"id": "everyone reads", "rules": ["read", "deliver"], "subjects": [*roles(services), "router certificate"]},
        {"id": "routers link", "rules": ["link"], "subjects": [ROUTER, "router certificate"]},
    ]
    for role in roles(services):
        if role in (READER, ROUTER):
            continue
        own = owned_keys(role, vehicle, services, producers)
        rule_ids = []
        if own:
            rules.append({"id": f"{role} writes", "permission": "allow", "flows": ["ingress"], "messages": _WRITE,
                          "key_exprs": own})
            rule_ids.append(f"{role} writes")
        if role in services:
            rules.append({"id": f"{role} is alive", "permission": "allow", "flows": ["ingress"],
                          "messages": ["liveliness_token"], "key_exprs": [k.liveliness(role)]})
            rule_ids.append(f"{role} is alive")
        if rule_ids:
            policies.append({"id": f"{role} owns", "rules": rule_ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# --- credential files ------------------------------------------------------------------------------------


def make_credentials(folder: str | Path, names: list[str]) -> Path:
    """A fresh user and password for each of `names` in `folder` (created, mode 0700): `<name>.json` each
    and the router's dictionary `passwords`, every file mode 0600. Returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    lines = []
    for name in names:
        K.check_name("role", name)
        password = secrets.token_urlsafe(24)
        _write_private(folder / f"{name}{CREDENTIAL_SUFFIX}", json.dumps({"user": name, "password": password}))
        lines.append(f"{name}:{password}")
    _write_private(folder / DICTIONARY, "\n".join(lines) + "\n")
    return folder


def has_credentials(folder: str | Path) -> bool:
    return (Path(folder) / DICTIONARY).is_file()


def credential_file(folder: str | Path, role: str) -> Path:
    return Path(folder) / f"{role}{CREDENTIAL_SUFFIX}"


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT


def read_credential(path: str | Path) -> tuple[str, str]:
    """(user, password) of a credential file ({"user": ..., "password": ...}); CredentialError names the file
    and what is wrong."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CredentialError(f"{path}: no such credential file") from None
    except OSError as e:
        raise CredentialError(f"{path}: cannot read the credential file ({e.strerror})") from None
    if len(raw) > 4096:
        raise CredentialError(f"{path}: {len(raw)} bytes, not a credential file (expected a small JSON object)")
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise CredentialError(f"{path}: not JSON ({e})") from None
    if not isinstance(obj, dict) or set(obj) != {"user", "password"}:
        raise CredentialError(f"{path}: expected {{\"user\": ..., \"password\": ...}}, got keys "
                              f"{sorted(obj) if isinstance(obj, dict) else type(obj).__name__}")
    user, password = obj["user"], obj["password"]
    if not isinstance(user, str) or not re.fullmatch(r"[A-Za-z0-9_\-]+", user):
        raise CredentialError(f"{path}: field 'user': expected a name of letters, digits, '_' and '-', got {user!r}")
    if not isinstance(password, str) or not password or ":" in password or "\n" in password:
        raise CredentialError(f"{path}: field 'password': expected a non-empty string without ':' or newlines")
    return user, password


# --- finding a stack's credentials by router endpoint -------------------------------------------------------


def registry_dir() -> Path:
    """Where running stacks register their credentials for the same user's tools (mode 0700)."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    d = Path(base) / f"quadscout-{os.getuid()}" / "stacks"
    d.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):
        os.chmod(d.parent, 0o700)
        os.chmod(d, 0o700)
    return d


def _slug(endpoint: str) -> str:
    ep = endpoint.split("#", 1)[0].replace("localhost", "127.0.0.1").replace("0.0.0.0", "127.0.0.1")
    return re.sub(r"[^A-Za-z0-9.]+", "_", ep)


def register(endpoints: list[str], folder: str | Path, pid: int | None = None) -> list[Path]:
    """Record that the stack whose router listens on `endpoints` has its credentials in `folder`."""
    entry = json.dumps({"credentials_dir": str(Path(folder).resolve()), "pid": pid or os.getpid()})
    out = []
    for ep in endpoints:
        p = registry_dir() / _slug(ep)
        _write_private(p, entry)
        out.append(p)
    return out


def unregister(entries: list[Path]) -> None:
    for p in entries:
        with contextlib.suppress(OSError):
            p.unlink()


def find_credential(endpoint: str, role: str) -> Path | None:
    """The credential file of `role` for the running stack whose router listens on `endpoint`, if this user's
    supervisor registered one (and is still running); else None."""
    try:
        entry = json.loads((registry_dir() / _slug(endpoint)).read_text())
        pid, folder = int(entry["pid"]), Path(entry["credentials_dir"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None  # a stack that died without unregistering
    except PermissionError:
        pass
    path = credential_file(folder, role)
    return path if path.is_file() else None


def markdown_table(vehicle: str, services: list[str], producers: dict[str, str] | None = None) -> str:
    """docs/security.md's table: what each role may publish (key expressions under quadscout/<vehicle>/)."""
    prefix = K.Keys(vehicle).prefix
    rows = ["| role | may publish (and answer queries for) | liveliness token |", "|---|---|---|"]
    for role in roles(services):
        own = owned_keys(role, vehicle, services, producers or {})
        keys = ", ".join(f"`{k[len(prefix):] if k.startswith(prefix) else k}`" for k in own) or "nothing"
        if role == ROUTER:
            keys = "everything it forwards (another router of the stack has checked its own clients)"
        token = f"`node/{role}`" if role in services else "—"
        rows.append(f"| {role} | {keys} | {token} |")
    return "\n".join(rows)
