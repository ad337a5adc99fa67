"""Per-stack credentials and the router's access-control list.

``scaffold up`` (compose) writes ``<data_dir>/credentials.json`` (mode 0600) once: one
random password per role (each service, the orchestrator, an observer, a peer router).
Every process of the stack reads it from its data dir and logs in as its role; the router
refuses a session without valid credentials (zenoh user/password authentication) and
enforces an access-control list generated from the key declarations and
``services.contracts.access``: a service publishes and answers only under its own prefix
(force_control also publishes the sim's command key, as declared), the orchestrator calls
every key, and an observer subscribes and calls only the queries that read.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from services.common.errors import ConfigError
from services.contracts.access import OBSERVER, ORCHESTRATOR, ROLES, ROUTER, effect, publisher
from services.contracts.keys import all_keys
from services.contracts.keys.common import PROCESSES

CREDENTIALS_FILE = "credentials.json"
CREDENTIALS_ENV = "SCAFFOLD_CREDENTIALS"
FORMAT = 1

#: every message kind zenoh's access control knows (1.x)
MESSAGES = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
            "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
_READ_MSGS = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]


def credentials_path(data_dir: str | os.PathLike[str]) -> Path:
    """Where a stack's credentials are: ``$SCAFFOLD_CREDENTIALS`` or the data dir's file."""
    env = os.environ.get(CREDENTIALS_ENV)
    return Path(env).expanduser() if env else Path(data_dir).expanduser() / CREDENTIALS_FILE


def ensure_credentials(data_dir: str | os.PathLike[str]) -> Path:
    """The stack's credentials file, created (0600, a fresh password per role) if absent.

    Created with O_EXCL, so two launchers racing on one data dir agree on one file."""
    path = credentials_path(data_dir)
    if path.exists():
        load_credentials(path)  # refuse a damaged or world-readable file now, not later
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "users": {r: secrets.token_urlsafe(24) for r in ROLES}}
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return path
    with os.fdopen(fd, "w") as fh:
        json.dump(doc, fh, indent=1)
    return path


def load_credentials(path: Path) -> dict[str, str]:
    """role -> password; ConfigError naming the file when it is unreadable, malformed or
    readable by other users (a password others can read authenticates nobody)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError as exc:
        raise ConfigError("credentials", f"no credentials file {path}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError("credentials", f"{path} is readable by other users (mode "
                          f"{stat.S_IMODE(mode):o}): chmod 600 {path}")
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError("credentials", f"{path}: {exc}") from exc
    users = doc.get("users") if isinstance(doc, dict) else None
    if doc.get("format") != FORMAT or not isinstance(users, dict) or not all(
            isinstance(k, str) and isinstance(v, str) and v for k, v in users.items()):
        raise ConfigError("credentials", f"{path}: not a scaffold credentials file "
                          f"(format {FORMAT}, users: role -> password)")
    return users


def password_for(users: Mapping[str, str], role: str, path: Path) -> str:
    """``role``'s password from a loaded credentials file (``path`` names it in the error)."""
    if role not in users:
        raise ConfigError("credentials", f"{path} has no user {role!r} (has {sorted(users)})")
    return users[role]


def router_id(users: Mapping[str, str], endpoint: str) -> str:
    """The zenoh id of the stack's router at ``endpoint``: derived from the stack's secret,
    so a router joined to it (two hosts) recognises it by id, which only a holder of the
    credentials can compute. (The router that opens a link to another logs in by name; the
    one it opens the link to presents no name, only its id.)"""
    key = users[ROUTER].encode()
    return hmac.new(key, endpoint.encode(), hashlib.sha256).hexdigest()[:32].lstrip("0")


def write_dictionary(users: Mapping[str, str], out: Path) -> Path:
    """The router's user:password dictionary (zenoh's format), 0600, beside the credentials."""
    tmp = out.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write("".join(f"{u}:{p}\n" for u, p in sorted(users.items())))
    os.replace(tmp, out)
    return out


def _rule(rid: str, messages: list[str], keys: list[str], flow: str = "ingress") -> dict:
    return {"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": sorted(keys)}


def acl_config(peer_ids: list[str] | None = None) -> dict[str, Any]:
    """zenoh 1.x ``access_control``: deny by default, then each role's ingress rights.

    Egress (what the router delivers to a session) is open: what a role may receive is
    bounded by what it may subscribe to and ask, and by what others may send. ``peer_ids``:
    the zenoh ids of the routers this one opens links to (they present no user name)."""
    keys = all_keys()
    reads = sorted({f"scaffold/*/{k.service}/{k.path}" for k in keys
                    if k.kind == "query" and effect(k.service, k.path) == "read"}
                   | {f"scaffold/*/{s}/{p}" for s in PROCESSES for p in ("health", "state")})
    rules = [
        _rule("deliver", list(MESSAGES), ["**"], "egress"),
        _rule("watch", _READ_MSGS, ["scaffold/**"]),
        _rule("ask-reads", ["query"], reads),
        _rule("ask-all", ["query"], ["scaffold/**"]),
        _rule("peer", list(MESSAGES), ["**"]),
        _rule("own-orchestrator", ["put", "delete"], ["scaffold/*/orchestrator/**"]),
    ]
    policies = [
        {"rules": ["deliver", "watch", "ask-reads"], "subjects": [OBSERVER]},
        {"rules": ["deliver", "watch", "ask-all", "own-orchestrator"], "subjects": [ORCHESTRATOR]},
        {"rules": ["deliver", "peer"], "subjects": [ROUTER, *(["peer-routers"] if peer_ids
                                                             else [])]},
    ]
    # keys a service publishes under another's prefix (the sim's command key), looked up once
    foreign = {(k.service, k.path): publisher(k.service, k.path) for k in keys}
    for svc in PROCESSES:
        extra = sorted(f"scaffold/*/{s}/{p}" for (s, p), who in foreign.items()
                       if who == svc and s != svc)
        rules.append(_rule(f"own-{svc}", ["put", "delete", "declare_queryable", "reply"],
                           [f"scaffold/*/{svc}/**", *extra]))
        rules.append(_rule(f"token-{svc}", ["liveliness_token"], [f"scaffold/*/alive/{svc}/*"]))
        policies.append({"rules": ["deliver", "watch", "ask-all", f"own-{svc}", f"token-{svc}"],
                         "subjects": [svc]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": r, "usernames": [r]} for r in ROLES]
        + ([{"id": "peer-routers", "zids": sorted(peer_ids)}] if peer_ids else []),
        "policies": policies,
    }
