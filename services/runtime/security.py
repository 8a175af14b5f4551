"""Zenoh security configs for the twr stack: user/password authentication, access control
and (optionally) TLS, written to a directory at deployment time (docs/SECURITY.md).

``python -m twr.services.runtime.security init DIR [--tls] [--prefix twr]`` (or
``twr up --secure DIR``, which calls :func:`ensure`) writes::

    DIR/credentials.txt   the router's user:password dictionary (mode 0600)
    DIR/router.json5      router: usrpwd (dictionary) + access_control (+ TLS listener)
    DIR/<user>.json5      one client config per user: its user/password (+ TLS root CA)
    DIR/tls/              with --tls: ca.pem, router-cert.pem, router-key.pem (openssl CLI)

Users (and what the router lets them do; everything else is denied):

* ``planner``   put wheels/ref, trajectory, events; subscribe state, waypoints, stop;
                queryable plan; liveliness tokens; liveliness subscriber on alive/simulator.
* ``simulator`` put state, events; subscribe wheels/ref; liveliness tokens.
* ``monitor``   subscribe state, events, trajectory, wheels/ref; queryable metrics[/**];
                liveliness tokens.
* ``cli``       put waypoints, stop; get plan, metrics[/**]; subscribe events, state,
                trajectory (read only); liveliness queries and subscribers.
* ``launcher``  liveliness subscriber and queries (the readiness watcher of ``twr up``).

Passwords are random (``secrets.token_urlsafe``) and generated once: an existing
``credentials.txt`` is kept, so re-running ``init`` only rewrites the JSON5 files.  Configs
carry no endpoints: ``--listen`` / ``--connect`` flags give them (``tls/127.0.0.1:7447``
with TLS).  Nothing secret is in the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twr.services.runtime.flags import tx_queue_tree
from twr.services.wire import DEFAULT_PREFIX

USERS: tuple[str, ...] = ("planner", "simulator", "monitor", "cli", "launcher")
CREDENTIALS = "credentials.txt"


@dataclass(frozen=True)
class SecureDir:
    """Paths of one generated security directory."""

    root: Path

    @property
    def credentials(self) -> Path:
        return self.root / CREDENTIALS

    @property
    def router(self) -> Path:
        return self.root / "router.json5"

    def client(self, user: str) -> Path:
        return self.root / f"{user}.json5"

    @property
    def tls_dir(self) -> Path:
        return self.root / "tls"

    @property
    def ca(self) -> Path:
        return self.tls_dir / "ca.pem"

    @property
    def tls(self) -> bool:
        return self.ca.is_file()


# ---------------------------------------------------------------------------- ACL
def _keys(prefix: str) -> dict[str, str]:
    p = prefix
    return {
        "waypoints": f"{p}/*/waypoints", "stop": f"{p}/*/stop", "plan": f"{p}/*/plan",
        "ref": f"{p}/*/wheels/ref", "state": f"{p}/*/state", "trajectory": f"{p}/*/trajectory",
        "events": f"{p}/*/events", "metrics": f"{p}/*/metrics",
        "metrics_deep": f"{p}/*/metrics/**", "alive": f"{p}/*/alive/*",
        "alive_sim": f"{p}/*/alive/simulator", "all": f"{p}/**",
    }


def _grants(prefix: str) -> dict[str, list[tuple[str, list[str], list[str]]]]:
    """Per user: (flow, messages, keys) allowed at the router.  ``ingress`` is what the
    user sends to the router, ``egress`` what the router sends to the user (including the
    declarations a publisher or querier needs to learn where its messages go)."""
    k = _keys(prefix)

    def publish(*names: str) -> list[tuple[str, list[str], list[str]]]:
        keys = [k[n] for n in names]
        return [("ingress", ["put"], keys), ("egress", ["declare_subscriber"], keys)]

    def subscribe(*names: str) -> list[tuple[str, list[str], list[str]]]:
        keys = [k[n] for n in names]
        return [("ingress", ["declare_subscriber"], keys), ("egress", ["put"], keys)]

    def serve(*names: str) -> list[tuple[str, list[str], list[str]]]:
        keys = [k[n] for n in names]
        return [("ingress", ["declare_queryable", "reply"], keys), ("egress", ["query"], keys)]

    def ask(*names: str) -> list[tuple[str, list[str], list[str]]]:
        keys = [k[n] for n in names]
        return [("ingress", ["query"], keys), ("egress", ["reply", "declare_queryable"], keys)]

    token = [("ingress", ["liveliness_token"], [k["alive"]])]
    watch = [("ingress", ["declare_liveliness_subscriber", "liveliness_query"], [k["all"]]),
             ("egress", ["liveliness_token"], [k["all"]])]
    return {
        "planner": [*publish("ref", "trajectory", "events"),
                    *subscribe("state", "waypoints", "stop"), *serve("plan"), *token,
                    ("ingress", ["declare_liveliness_subscriber", "liveliness_query"],
                     [k["alive_sim"]]),
                    ("egress", ["liveliness_token"], [k["alive_sim"]])],
        "simulator": [*publish("state", "events"), *subscribe("ref"), *token],
        "monitor": [*subscribe("state", "events", "trajectory", "ref"),
                    *serve("metrics", "metrics_deep"), *token],
        "cli": [*publish("waypoints", "stop"), *ask("plan", "metrics", "metrics_deep"),
                *subscribe("events", "state", "trajectory"), *watch],
        "launcher": watch,
    }


def access_control(prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, allow per user."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for user, grants in _grants(prefix).items():
        ids = []
        for i, (flow, messages, keys) in enumerate(grants):
            rid = f"{user}-{i}-{flow}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow],
                          "messages": messages, "key_exprs": keys})
            ids.append(rid)
        subjects.append({"id": f"user-{user}", "usernames": [user]})
        policies.append({"id": f"policy-{user}", "rules": ids, "subjects": [f"user-{user}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


# ---------------------------------------------------------------------------- files
def _write_private(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_credentials(path: Path) -> dict[str, str]:
    users: dict[str, str] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        user, sep, password = line.strip().partition(":")
        if sep and user:
            users[user] = password
    return users


def _credentials(sd: SecureDir) -> dict[str, str]:
    users = read_credentials(sd.credentials) if sd.credentials.is_file() else {}
    missing = [u for u in USERS if u not in users]
    if missing:
        for user in missing:
            users[user] = secrets.token_urlsafe(18)  # URL-safe: no ':' nor newline
        _write_private(sd.credentials, "".join(f"{u}:{p}\n" for u, p in users.items()))
    return users


def generate_tls(sd: SecureDir, hosts: Sequence[str] = ("127.0.0.1", "localhost")) -> None:
    """A CA and a router certificate (SAN: ``hosts``) with the openssl CLI; keys 0600."""
    openssl = shutil.which("openssl")
    if openssl is None:
        raise RuntimeError("TLS needs the openssl command-line tool, which is not installed")
    d = sd.tls_dir
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    san = ",".join(f"IP:{h}" if h.replace(".", "").isdigit() else f"DNS:{h}" for h in hosts)

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, timeout=60)

    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "365", "-subj",
        "/CN=twr-ca", "-keyout", str(d / "ca-key.pem"), "-out", str(d / "ca.pem"),
        "-addext", "basicConstraints=critical,CA:TRUE", "-addext",
        "keyUsage=critical,keyCertSign,cRLSign")
    run("req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=twr-router", "-keyout",
        str(d / "router-key.pem"), "-out", str(d / "router.csr"))
    ext = d / "router-ext.cnf"
    ext.write_text(f"subjectAltName={san}\nextendedKeyUsage=serverAuth\n"
                   "basicConstraints=CA:FALSE\n")
    run("x509", "-req", "-in", str(d / "router.csr"), "-CA", str(d / "ca.pem"), "-CAkey",
        str(d / "ca-key.pem"), "-CAcreateserial", "-days", "365", "-sha256", "-extfile",
        str(ext), "-out", str(d / "router-cert.pem"))
    for name in ("ca-key.pem", "router-key.pem"):
        os.chmod(d / name, 0o600)
    (d / "router.csr").unlink(missing_ok=True)


def _path(sd: SecureDir, path: Path, config_root: str | None) -> str:
    """``path`` as the reading process sees it: absolute here, or under ``config_root``
    (the directory's mount point in a container)."""
    if config_root is None:
        return str(path.resolve())
    return str(Path(config_root) / path.resolve().relative_to(sd.root.resolve()))


def router_config(sd: SecureDir, prefix: str = DEFAULT_PREFIX, *,
                  config_root: str | None = None,
                  listen: Sequence[str] | None = None) -> dict[str, Any]:
    """The router's config; with ``listen`` a complete one (mode, listeners, no multicast),
    as the router image needs, otherwise the flags of ``twr-router`` supply those."""
    _credentials(sd)
    conf: dict[str, Any] = {}
    if listen:
        conf.update({"mode": "router", "listen": {"endpoints": list(listen)},
                     "scouting": {"multicast": {"enabled": False}}})
    conf.update({
        # A router that only accepts clients needs the dictionary, not credentials of its own.
        "transport": {"auth": {"usrpwd": {
            "dictionary_file": _path(sd, sd.credentials, config_root)}}},
        "access_control": access_control(prefix),
    })
    # The router forwards every robot's references at REAL_TIME to several subscribers: the
    # deeper queue of the services' own configs (the router image reads only this file).
    conf["transport"]["link"] = tx_queue_tree()["transport"]["link"]
    if sd.tls:
        conf["transport"]["link"]["tls"] = {
            "listen_certificate": _path(sd, sd.tls_dir / "router-cert.pem", config_root),
            "listen_private_key": _path(sd, sd.tls_dir / "router-key.pem", config_root),
        }
    return conf


def client_config(sd: SecureDir, user: str, *, config_root: str | None = None
                  ) -> dict[str, Any]:
    users = _credentials(sd)
    conf: dict[str, Any] = {"transport": {"auth": {"usrpwd": {
        "user": user, "password": users[user]}}}}
    if sd.tls:
        conf["transport"]["link"] = {"tls": {
            "root_ca_certificate": _path(sd, sd.ca, config_root)}}
    return conf


def ensure(root: str | Path, *, tls: bool = False, prefix: str = DEFAULT_PREFIX,
           config_root: str | None = None, router_listen: Sequence[str] | None = None,
           ) -> SecureDir:
    """Create (or refresh) the directory: credentials and TLS files kept, configs rewritten."""
    sd = SecureDir(Path(root))
    sd.root.mkdir(parents=True, exist_ok=True)
    os.chmod(sd.root, 0o700)
    if tls and not sd.tls:
        generate_tls(sd)
    router = router_config(sd, prefix, config_root=config_root, listen=router_listen)
    _write_private(sd.router, json.dumps(router, indent=2) + "\n")
    for user in USERS:
        conf = client_config(sd, user, config_root=config_root)
        _write_private(sd.client(user), json.dumps(conf, indent=2) + "\n")
    return sd


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m twr.services.runtime.security",
                                     description="Write Zenoh security configs for twr.")
    sub = parser.add_subparsers(dest="cmd", required=True)
    init = sub.add_parser("init", help="create or refresh a security directory")
    init.add_argument("dir", help="target directory (created 0700; keep it out of git)")
    init.add_argument("--tls", action="store_true",
                      help="also generate a CA and a router certificate (openssl)")
    init.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix (default twr)")
    init.add_argument("--config-root", default=None, metavar="PATH",
                      help="write file paths as seen under PATH (the directory's mount point "
                      "in containers, e.g. /secure for docker/compose.secure.yaml)")
    init.add_argument("--router-listen", action="append", default=None, metavar="ENDPOINT",
                      help="write a complete router config listening on ENDPOINT "
                      "(repeatable; for the eclipse/zenoh image)")
    args = parser.parse_args(argv)
    try:
        sd = ensure(args.dir, tls=args.tls, prefix=args.prefix, config_root=args.config_root,
                    router_listen=args.router_listen)
    except (OSError, RuntimeError, subprocess.CalledProcessError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {sd.router}, {', '.join(str(sd.client(u)) for u in USERS)}"
          f"{' and TLS files in ' + str(sd.tls_dir) if sd.tls else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
