"""Secured deployment: ``mtlplan certs``, the zenoh configs of deploy/security.py, and a live check.

The live test runs a zenoh router with mutual TLS + user/password and real
sessions in separate processes on 127.0.0.1: two credentialed hosts exchange
run data and see each other's liveliness; peers without a client certificate,
with a certificate of another CA, with a wrong or no password, or speaking plain
tcp neither get data into the run nor out of it; a credentialed host refuses a
router whose certificate another CA signed.

Run as a script, this file is the child process: ``router`` or ``node``.
"""
from __future__ import annotations

import json
import os
import re
import selectors
import shutil
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy.cli import main
from deploy.security import SecurityError, client_config, create_fleet, read_dictionary, router_config, write_config

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "deploy" / "zenoh"
RUN = "secure-demo"
WINDOW_S = 3.0  # how long every node publishes and listens
PATIENCE_S = 15.0  # how long a credentialed host waits for its partner on a loaded machine

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl command is not installed")


def _load(path: Path) -> dict[str, Any]:
    """A config written by :func:`write_config` (``//`` comment lines, then JSON)."""
    text = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("//"))
    return json.loads(text)


def _zenoh_view(path: Path, key: str) -> Any:
    """The value zenoh itself parses from ``path`` at ``key`` (``a/b/c``)."""
    return json.loads(zenoh.Config.from_file(str(path)).get_json(key))


# ---------------------------------------------------------------------------
# mtlplan certs


@needs_openssl
def test_certs_writes_a_ca_router_and_hosts_with_matching_configs(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    fleet = tmp_path / "fleet"
    assert main(["certs", str(fleet), "--hosts", "robot1", "base", "--router", "10.0.0.2",
                 "--router", "gate.lan", "--port", "7555"]) == 0
    out = capsys.readouterr().out
    assert "mtlplan router --config" in out and "robot1" in out

    ca = fleet / "ca" / "ca.pem"
    for folder in (fleet / "router", fleet / "hosts" / "robot1", fleet / "hosts" / "base"):
        done = subprocess.run(["openssl", "verify", "-CAfile", str(ca), str(folder / "cert.pem")],
                              capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        assert (folder / "ca.pem").read_bytes() == ca.read_bytes()
        for secret in ("key.pem", "zenoh.json5"):
            assert stat.S_IMODE((folder / secret).stat().st_mode) == 0o600
    assert stat.S_IMODE((fleet / "ca" / "ca-key.pem").stat().st_mode) == 0o600

    names = subprocess.run(["openssl", "x509", "-in", str(fleet / "router" / "cert.pem"), "-noout", "-ext",
                            "subjectAltName"], capture_output=True, text=True, check=True).stdout
    assert "IP Address:10.0.0.2" in names and "DNS:gate.lan" in names and "DNS:localhost" in names

    router = fleet / "router" / "zenoh.json5"
    assert _zenoh_view(router, "listen/endpoints") == ["tls/[::]:7555"]
    assert _zenoh_view(router, "transport/link/tls/enable_mtls") is True
    users = read_dictionary(fleet / "router" / "users.txt")
    assert sorted(users) == ["base", "robot1"]
    for host in ("robot1", "base"):
        config = fleet / "hosts" / host / "zenoh.json5"
        assert _zenoh_view(config, "connect/endpoints") == ["tls/10.0.0.2:7555"]
        auth = _zenoh_view(config, "transport/auth/usrpwd")
        assert auth["user"] == host and auth["password"] == users[host]
    assert users["robot1"] != users["base"]


@needs_openssl
def test_certs_adds_hosts_under_the_same_ca_and_replaces_only_with_force(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    fleet = tmp_path / "fleet"
    assert main(["certs", str(fleet), "--hosts", "robot1"]) == 0
    ca_before = (fleet / "ca" / "ca.pem").read_bytes()
    first = read_dictionary(fleet / "router" / "users.txt")

    assert main(["certs", str(fleet), "--hosts", "robot2"]) == 0
    assert (fleet / "ca" / "ca.pem").read_bytes() == ca_before
    assert "kept" in capsys.readouterr().out
    added = read_dictionary(fleet / "router" / "users.txt")
    assert added["robot1"] == first["robot1"] and sorted(added) == ["robot1", "robot2"]

    assert main(["certs", str(fleet), "--hosts", "robot1"]) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert main(["certs", str(fleet), "--hosts", "robot1", "--force"]) == 0
    assert read_dictionary(fleet / "router" / "users.txt")["robot1"] != first["robot1"]
    assert (fleet / "ca" / "ca.pem").read_bytes() == ca_before


@pytest.mark.parametrize("argv, message", [
    (["--hosts", "bad/name"], "host name 'bad/name' is not valid"),
    (["--hosts", "a", "a"], "host 'a' is given more than once"),
    (["--hosts", "router"], "'router' is reserved"),
    (["--hosts", "a", "--router", "::1"], "IPv6"),
    (["--hosts", "a", "--port", "0"], "port 0 is not in 1..65535"),
    (["--hosts", "a", "--days", "0"], "at least 1 day"),
])
@needs_openssl
def test_certs_rejects_bad_input_with_one_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                   argv: list[str], message: str) -> None:
    assert main(["certs", str(tmp_path / "fleet"), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_config_helpers_refuse_plaintext_endpoints_and_bad_users() -> None:
    with pytest.raises(SecurityError, match=re.escape("'tcp/127.0.0.1:7447' is not a TLS endpoint")):
        client_config("ca.pem", "c.pem", "k.pem", ["tcp/127.0.0.1:7447"], "robot1", "pw")
    with pytest.raises(SecurityError, match="cannot contain ':'"):
        client_config("ca.pem", "c.pem", "k.pem", ["tls/127.0.0.1:7447"], "robot:1", "pw")
    with pytest.raises(SecurityError, match="at least one tls/HOST:PORT"):
        router_config("ca.pem", "c.pem", "k.pem", [], "users.txt")


@pytest.mark.parametrize("name, keys", [
    ("secure-router.json5", ["mode", "scouting/multicast/enabled", "transport/link/protocols",
                             "transport/link/tx/lease", "transport/link/tls", "transport/auth/usrpwd"]),
    ("secure-client.json5", ["mode", "scouting/multicast/enabled", "transport/link/protocols",
                             "transport/link/tx/lease", "transport/link/tls", "transport/auth/usrpwd"]),
])
def test_example_configs_say_what_the_helpers_write(tmp_path: Path, name: str, keys: list[str]) -> None:
    """The hand-commented examples in deploy/zenoh parse in zenoh and match the helpers' settings."""
    example = EXAMPLES / name
    tls = _zenoh_view(example, "transport/link/tls")
    if name.startswith("secure-router"):
        made = router_config(tls["root_ca_certificate"], tls["listen_certificate"], tls["listen_private_key"],
                             _zenoh_view(example, "listen/endpoints"),
                             _zenoh_view(example, "transport/auth/usrpwd")["dictionary_file"])
    else:
        auth = _zenoh_view(example, "transport/auth/usrpwd")
        made = client_config(tls["root_ca_certificate"], tls["connect_certificate"], tls["connect_private_key"],
                             _zenoh_view(example, "connect/endpoints"), auth["user"], auth["password"])
    helper = write_config(made, tmp_path / "helper.json5", "helper output")
    for key in keys:
        assert _zenoh_view(example, key) == _zenoh_view(helper, key), key


# ---------------------------------------------------------------------------
# the live check


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _spawn(args: list[str], log: Path, stdin: int | None = subprocess.DEVNULL) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    with log.open("w") as errors:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([sys.executable, __file__, *args], stdin=stdin, stdout=subprocess.PIPE,
                                stderr=errors, text=True, env=env, cwd=REPO)


def _first_line(process: subprocess.Popen[str], timeout_s: float) -> str:
    """The child's first stdout line, or '' if it prints none within ``timeout_s``."""
    assert process.stdout is not None
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        if not selector.select(timeout_s):
            return ""
    return process.stdout.readline().strip()


def _intruder(base: dict[str, Any], path: Path, *, drop_certificate: bool = False,
              certificate: Path | None = None, key: Path | None = None,
              password: str | None = None, drop_password: bool = False) -> Path:
    """A peer-mode copy of a host's config with one credential taken away or swapped.

    Peer mode opens even when no link comes up, so the intruder really holds a
    subscriber and a publisher on the run's keys while zenoh retries.
    """
    config = json.loads(json.dumps(base))
    config["mode"] = "peer"
    config["listen"] = {"endpoints": []}
    tls = config["transport"]["link"]["tls"]
    if drop_certificate:
        for field in ("connect_certificate", "connect_private_key", "enable_mtls"):
            tls.pop(field)
    if certificate is not None and key is not None:
        tls["connect_certificate"], tls["connect_private_key"] = str(certificate), str(key)
    if password is not None:
        config["transport"]["auth"]["usrpwd"]["password"] = password
    if drop_password:
        del config["transport"]["auth"]
    return write_config(config, path, "intruder")


@pytest.mark.slow
@needs_openssl
def test_only_credentialed_hosts_exchange_data_in_a_secured_run(tmp_path: Path) -> None:
    fleet = create_fleet(tmp_path / "fleet", ["robot1", "robot2"], routers=["127.0.0.1"])
    rogue = create_fleet(tmp_path / "rogue", ["mallory"], routers=["127.0.0.1"])
    port, rogue_port = _free_port(), _free_port()
    endpoint = f"tls/127.0.0.1:{port}"

    robot1 = _load(fleet.host_dirs["robot1"] / "zenoh.json5")
    password = robot1["transport"]["auth"]["usrpwd"]["password"]
    intruders = {
        "nocert": _intruder(robot1, tmp_path / "nocert.json5", drop_certificate=True),
        "otherca": _intruder(robot1, tmp_path / "otherca.json5",
                             certificate=rogue.host_dirs["mallory"] / "cert.pem",
                             key=rogue.host_dirs["mallory"] / "key.pem"),
        "wrongpw": _intruder(robot1, tmp_path / "wrongpw.json5", password=password + "x"),
        "nopw": _intruder(robot1, tmp_path / "nopw.json5", drop_password=True),
        "plaintcp": write_config({"mode": "peer", "listen": {"endpoints": []},
                                  "scouting": {"multicast": {"enabled": False}}},
                                 tmp_path / "plaintcp.json5", "stock zenoh peer"),
    }
    plain_endpoint = f"tcp/127.0.0.1:{port}"

    processes: list[subprocess.Popen[str]] = []
    try:
        router = _spawn(["router", RUN,
                         str(fleet.router_dir / "zenoh.json5"), endpoint,
                         str(rogue.router_dir / "zenoh.json5"), f"tls/127.0.0.1:{rogue_port}"],
                        tmp_path / "router.err", stdin=subprocess.PIPE)
        processes.append(router)
        ready = _first_line(router, timeout_s=15)
        if ready.startswith("unsupported"):
            pytest.skip(f"this eclipse-zenoh wheel cannot listen on TLS: {ready}")
        assert ready == "ready", (tmp_path / "router.err").read_text()[-2000:]

        nodes = {  # name: config, endpoint, the partner it waits for ("-": none)
            "robot1": [str(fleet.host_dirs["robot1"] / "zenoh.json5"), endpoint, "robot2"],
            "robot2": [str(fleet.host_dirs["robot2"] / "zenoh.json5"), endpoint, "robot1"],
            "deceived": [str(fleet.host_dirs["robot1"] / "zenoh.json5"), f"tls/127.0.0.1:{rogue_port}", "-"],
            **{name: [str(path), plain_endpoint if name == "plaintcp" else endpoint, "-"]
               for name, path in intruders.items()},
        }
        children = {name: _spawn(["node", RUN, name, *args], tmp_path / f"{name}.err")
                    for name, args in nodes.items()}
        processes += children.values()
        reports = {}
        for name, child in children.items():
            out, _ = child.communicate(timeout=30)
            assert child.returncode == 0, (name, (tmp_path / f"{name}.err").read_text()[-2000:])
            reports[name] = json.loads(out.strip().splitlines()[-1])
        out, _ = router.communicate(timeout=10)
        assert router.returncode == 0, (tmp_path / "router.err").read_text()[-2000:]
        heard_by_router = json.loads(out.strip().splitlines()[-1])
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait(timeout=5)

    # credentialed hosts: connected to the router, data and liveliness flow both ways
    for me, other in (("robot1", "robot2"), ("robot2", "robot1")):
        assert reports[me]["opened"] and reports[me]["routers"] == 1, reports[me]
        assert reports[me]["heard"] == [other], reports[me]
        assert reports[me]["alive"] == [other], reports[me]
    # the real router heard exactly the two of them; the rogue router heard nobody
    assert heard_by_router == {"legit": ["robot1", "robot2"], "rogue": []}

    # intruders: no router link, nothing received, and (above) nothing of theirs reached anyone
    for name in [*intruders, "deceived"]:
        report = reports[name]
        assert report["heard"] == [] and report["alive"] == [], report
        assert not report["opened"] or report["routers"] == 0, report
    assert not reports["deceived"]["opened"], "a client joined a router signed by another CA"


# ---------------------------------------------------------------------------
# child processes


def _router_main(run: str, pairs: list[str]) -> int:
    """Open one router session per (config, listen endpoint); report who published until stdin closes."""
    from spec.errors import MtlplanError
    from spec.keys import Keys
    from spec.transport import ZenohTransport, build_config

    keys = Keys(run)
    heard: dict[str, set[str]] = {}
    transports = []
    try:
        for label, (config, listen) in zip(("legit", "rogue"), zip(pairs[::2], pairs[1::2])):
            try:
                transport = ZenohTransport(build_config(listen=[listen], config_file=Path(config)))
            except MtlplanError as err:
                if "tls" in str(err).lower() and "unsupported" in str(err).lower():
                    print(f"unsupported: {err}", flush=True)
                    return 0
                raise
            transports.append(transport)
            senders = heard.setdefault(label, set())
            transport.subscribe(keys.everything,
                                lambda _key, payload, s=senders: s.add(payload.split(b":")[0].decode()))
        print("ready", flush=True)
        sys.stdin.read()
        print(json.dumps({label: sorted(names) for label, names in heard.items()}), flush=True)
    finally:
        for transport in transports:
            transport.close()
    return 0


def _node_main(run: str, name: str, config: str, connect: str, partner: str) -> int:
    """Publish ``name:i`` on the run while recording what others publish and who is alive.

    Runs for :data:`WINDOW_S`; a node with a ``partner`` goes on until it has heard
    it (at most :data:`PATIENCE_S`) and then 0.5 s more, so that a partner started
    late on a busy machine still hears it.
    """
    from spec.errors import MtlplanError
    from spec.keys import Keys
    from spec.transport import ZenohTransport, build_config

    keys = Keys(run)
    heard: set[str] = set()
    alive: set[str] = set()
    try:
        transport = ZenohTransport(build_config(connect=[connect], config_file=Path(config)))
    except MtlplanError as err:
        print(json.dumps({"opened": False, "error": str(err), "heard": [], "alive": [], "routers": 0}))
        return 0
    with transport:
        transport.subscribe(keys.everything, lambda _key, payload: heard.add(payload.split(b":")[0].decode()))
        transport.subscribe_liveliness(keys.all_alive("agent"),
                                       lambda key, up: alive.add(keys.parse(key).ident or "") if up else None)
        transport.declare_token(keys.alive("agent", name))
        start = time.monotonic()
        deadline, heard_partner = start + WINDOW_S, partner == "-"
        count = 0
        while (now := time.monotonic()) < deadline or (not heard_partner and now < start + PATIENCE_S):
            if not heard_partner and partner in heard:
                heard_partner, deadline = True, max(deadline, now + 0.5)
            transport.publish(keys.plan(name), f"{name}:{count}".encode())
            count += 1
            time.sleep(0.05)
        routers = len(list(transport.session.info.routers_zid()))
        print(json.dumps({"opened": True, "routers": routers, "sent": count,
                          "heard": sorted(heard - {name}), "alive": sorted(alive - {name})}))
    return 0


if __name__ == "__main__":
    role, run_name, *rest = sys.argv[1:]
    if role == "router":
        sys.exit(_router_main(run_name, rest))
    sys.exit(_node_main(run_name, *rest))
