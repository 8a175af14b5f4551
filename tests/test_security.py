"""Security: user/password authentication, access control and TLS (docs/SECURITY.md).

Credentials and certificates are generated at test time in a temporary directory
(services/security.py; TLS with the openssl CLI); nothing secret is in the repository.
The stacks are started by the launcher (``Stack`` with ``secure=DIR``, as ``twr up --secure``).
"""

from __future__ import annotations

import json
import shutil
import stat
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from tests.procs import WireRecorder, free_port, get_json, wait_for
from tests.test_compose import as_argv, compose_binary
from twr.services.runtime import security
from twr.services.runtime.flags import TX_QUEUE
from twr.services.tools.launcher import Stack, StackOptions

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[1]
TIME_SCALE = 4.0


def session_config(ep: str, conf_file: Path | None = None, **auth: str) -> zenoh.Config:
    conf = zenoh.Config.from_file(str(conf_file)) if conf_file else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if auth:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    return conf


def cannot_open(conf: zenoh.Config) -> bool:
    try:
        session = zenoh.open(conf)
    except zenoh.ZError:
        return True
    session.close()
    return False


@pytest.fixture
def secure_stack(tmp_path: Path, request) -> Iterator[dict[str, Any]]:
    tls = getattr(request, "param", False)
    ep = f"{'tls' if tls else 'tcp'}/127.0.0.1:{free_port()}"
    secdir = tmp_path / "secure"
    lines: list[str] = []
    opts = StackOptions(listen=[ep], multicast=False, robots=1, time_scale=TIME_SCALE,
                        db=str(tmp_path / "m.db"), ready_timeout=40.0, secure=str(secdir),
                        tls=tls)
    try:
        with Stack(opts, sink=lambda name, line: lines.append(f"{name}| {line}")) as st_:
            yield {"stack": st_, "ep": ep, "dir": security.SecureDir(secdir), "lines": lines}
    except Exception:
        print("\n".join(lines[-60:]))
        raise


def drive_goal(session: zenoh.Session, watch: WireRecorder, dx: float) -> dict[str, Any]:
    x, y, _ = watch.last_state("r1")["pose"]
    plan = get_json(session, "twr/r1/plan", {"points": [[x + dx, y]]})
    assert "plan_id" in plan, plan
    wait_for(lambda: watch.find_event(type="goal_reached", plan_id=plan["plan_id"]), 20.0,
             "goal_reached")
    return plan


def forged_ref(watch: WireRecorder, tag: str) -> bytes:
    now = watch.last_state("r1")["t"]
    n = 400  # 2 s of 4 rad/s on both wheels
    return msgpack.packb({"robot": "r1", "plan_id": tag, "epoch": tag, "seq": 1,
                          "t0": now, "dt": 0.005, "qd": [[4.0, 4.0]] * n,
                          "qdd": [[0.0, 0.0]] * n, "tau_ff": [[0.0, 0.0]] * n, "hold": False})


def test_security_directory(tmp_path: Path) -> None:
    sd = security.ensure(tmp_path / "s", config_root="/secure",
                         router_listen=["tcp/0.0.0.0:7447"])
    creds = security.read_credentials(sd.credentials)
    assert set(creds) == set(security.USERS) and len(set(creds.values())) == len(creds)
    assert all(len(p) >= 20 for p in creds.values())
    assert stat.S_IMODE(sd.root.stat().st_mode) == 0o700
    for path in [sd.credentials, sd.router, *(sd.client(u) for u in security.USERS)]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    router = json.loads(sd.router.read_text())
    assert router["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/secure/credentials.txt"
    assert router["mode"] == "router" and router["access_control"]["default_permission"] == "deny"
    # Credentials survive a refresh; every file is a valid zenoh config.
    again = security.ensure(tmp_path / "s")
    assert security.read_credentials(again.credentials) == creds
    for path in [again.router, *(again.client(u) for u in security.USERS)]:
        zenoh.Config.from_file(str(path))
    # The router image reads only this file: it carries the services' deeper reference queue.
    conf = zenoh.Config.from_file(str(again.router))
    for key, value in TX_QUEUE.items():
        assert json.loads(conf.get_json(key)) == json.loads(value), key
    cli = json.loads(again.client("cli").read_text())["transport"]["auth"]["usrpwd"]
    assert cli == {"user": "cli", "password": creds["cli"]}
    # Nothing secret is tracked by git.
    tracked = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    assert not [f for f in tracked if f.endswith((".pem", "credentials.txt"))]


def test_compose_secure_variant_validates() -> None:
    out = subprocess.run(
        [str(compose_binary()), "-f", str(REPO / "docker" / "compose.yaml"), "-f",
         str(REPO / "docker" / "compose.secure.yaml"), "config", "--format", "json"],
        capture_output=True, text=True, timeout=60, cwd=REPO, check=True,
    )
    services = json.loads(out.stdout)["services"]
    assert services["router"]["command"] == ["-c", "/secure/router.json5"]
    for name in ("planner", "simulator", "monitor"):
        argv = as_argv(services[name]["command"])
        assert argv[argv.index("--config") + 1] == f"/secure/{name}.json5", argv
        test = services[name]["healthcheck"]["test"]
        assert test[test.index("--config") + 1] == "/secure/launcher.json5"
        assert any(v["target"] == "/secure" and v.get("read_only") for v in
                   services[name]["volumes"])


def test_auth_and_access_control(secure_stack) -> None:
    ep, sd = secure_stack["ep"], secure_stack["dir"]
    creds = security.read_credentials(sd.credentials)
    # No credentials, a wrong password, an unknown user: the router refuses the session.
    assert cannot_open(session_config(ep))
    assert cannot_open(session_config(ep, user="cli", password="wrong"))
    assert cannot_open(session_config(ep, user="intruder", password=creds["cli"]))
    with zenoh.open(session_config(ep, sd.client("cli"))) as cli_s, \
            zenoh.open(session_config(ep, sd.client("cli"))) as observer:
        watch = WireRecorder()
        watch.subscribe(observer)
        wait_for(lambda: watch.last_state("r1"), 10.0, "states seen with CLI credentials")
        # The CLI user sends goals and reads metrics.
        plan = drive_goal(cli_s, watch, 0.25)
        metrics = list(cli_s.get("twr/r1/metrics", timeout=5.0))
        assert metrics and metrics[0].ok is not None
        bad = list(cli_s.get("twr/r1/plan", payload=b'{"points": [[1, "x"]]}', timeout=5.0))
        assert bad and bad[0].err is not None and b"points[0][1]" in bad[0].err.payload.to_bytes()
        # ... but cannot drive the wheels, fake a state or impersonate a queryable.
        time.sleep(0.3)
        t_forge = time.monotonic()
        for _ in range(5):
            cli_s.put("twr/r1/wheels/ref", forged_ref(watch, "forged-by-cli"))
            cli_s.put("twr/r1/state", msgpack.packb({"robot": "r1", "t": 0.0, "forged": True}))
            time.sleep(0.05)
        cli_s.declare_queryable("twr/r9/plan", lambda q: q.reply("twr/r9/plan", b"{}"))
        time.sleep(1.0)
        after = watch.states_since("r1", t_forge)
        assert after and not [s for s in after if s.get("forged")], "forged state delivered"
        assert all(s["plan_id"] == plan["plan_id"] and abs(s["v"]) < 1e-3 for s in after), \
            [(s["plan_id"], s["v"]) for s in after[-3:]]
        assert not [r for r in observer.get("twr/r9/plan", timeout=1.0) if r.ok is not None]
        # Control: the same reference from the planner's user is applied.
        with zenoh.open(session_config(ep, sd.client("planner"))) as planner_s:
            t_ok = time.monotonic()
            planner_s.put("twr/r1/wheels/ref", forged_ref(watch, "from-planner-user"))
            wait_for(lambda: any(s["plan_id"] == "from-planner-user"
                                 for s in watch.states_since("r1", t_ok)), 5.0,
                     "planner user's reference")
    # The twr CLI with the CLI user's config file, and without.
    base = [sys.executable, "-m", "twr.services.tools.cli", "metrics", "--robot", "r1",
            "--connect", ep, "--no-multicast-scouting"]
    ok = subprocess.run([*base, "--config", str(sd.client("cli"))], capture_output=True,
                        text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    refused = subprocess.run(base, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 4, refused.stderr
    assert not secure_stack["stack"].failed()


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
@pytest.mark.parametrize("secure_stack", [True], indirect=True)
def test_tls_with_generated_certificates(secure_stack) -> None:
    ep, sd = secure_stack["ep"], secure_stack["dir"]
    assert ep.startswith("tls/") and sd.tls
    port = ep.rsplit(":", 1)[1]
    creds = security.read_credentials(sd.credentials)
    # Plain TCP to the TLS port, and TLS without our CA, are refused.
    assert cannot_open(session_config(f"tcp/127.0.0.1:{port}", user="cli",
                                      password=creds["cli"]))
    assert cannot_open(session_config(ep, user="cli", password=creds["cli"]))
    with zenoh.open(session_config(ep, sd.client("cli"))) as cli_s:
        watch = WireRecorder()
        watch.subscribe(cli_s)
        wait_for(lambda: watch.last_state("r1"), 10.0, "states over TLS")
        drive_goal(cli_s, watch, 0.2)
    # The listener really speaks TLS with the generated certificate.
    probe = subprocess.run(
        ["openssl", "s_client", "-connect", f"127.0.0.1:{port}", "-CAfile", str(sd.ca),
         "-verify_return_error", "-brief"],
        input="", capture_output=True, text=True, timeout=20,
    )
    assert "Verification: OK" in probe.stderr + probe.stdout, probe.stderr
