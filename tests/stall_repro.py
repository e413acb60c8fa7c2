"""Reproduction of issue #13's wrong-key messages (not a test: it shows a zenoh fault that is not fixed).

``python tests/stall_repro.py [--shared-memory] [--drop] [--runs N]`` makes this process a zenoh router
(mtlplan's config; lease 1 s, or ``STALL_ROUTER_LEASE_MS``), starts 8 receivers with an agent's three
subscriptions (``hub/cmd/I``, ``env/state/I``, ``hub/status``; lease 20 s) and a publisher that puts 8 kB
payloads naming their own key on ``hub/cmd/0..7`` and ``hub/status`` every 5 ms (mtlplan's publishers:
congestion control BLOCK), stops 4 receivers (SIGSTOP, as an overloaded machine starves a process) for 3 s,
four times, and prints per run how many payloads arrived on a key not their own.  ``--drop`` publishes
with zenoh's default congestion control (DROP), ``--shared-memory`` turns zenoh's shared memory back on.

Measured (eclipse-zenoh 1.10.2, 2 shared cores), shared memory off (mtlplan's config): BLOCK, the router
closing the stalled receivers' links (its 1 s lease) and the receivers reconnecting: wrong payloads in
4 of 7 runs (6, 28, 2, 1 in one receiver: ``hub/status``'s bytes on ``env/state/2``, ``hub/cmd/2``'s on
``hub/status``, ``hub/cmd/1``'s on ``env/state/1``; only ever in a stopped receiver); BLOCK without the
reconnection (router lease 20 s): none in 5 runs; DROP: none in 12 runs.  Shared memory on, DROP: wrong
payloads in 7 of 27 runs (stops of 1-5 s, with or without reconnection; some bytes of freed memory).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

KEYS_RUN = "stall-repro"
SIZE = 8000
RECEIVERS = 8


def _config(endpoint: str, mode: str, shared_memory: bool) -> zenoh.Config:
    from spec.transport import build_config

    config = build_config(**({"listen": [endpoint]} if mode == "router" else {"connect": [endpoint]}),
                          mode=mode, multicast_scouting=False,
                          lease_ms=int(os.environ.get("STALL_ROUTER_LEASE_MS", "1000")) if mode == "router" else 20000)
    if shared_memory:
        config.insert_json5("transport/shared_memory/enabled", "true")
    return config


def publish(endpoint: str, shared_memory: bool, drop: bool) -> None:
    from spec.keys import Keys
    from spec.transport import ZenohTransport

    keys = Keys(KEYS_RUN)
    with ZenohTransport(_config(endpoint, "client", shared_memory)) as transport:
        names = [keys.hub_cmd(str(i)) for i in range(RECEIVERS)] + [keys.hub_status]
        while True:
            for key in names:
                data = (key + "|").encode().ljust(SIZE, b"x")
                if drop:
                    transport.session.put(key, data)
                else:
                    transport.publish(key, data)
            time.sleep(0.005)


def receive(endpoint: str, ident: str, shared_memory: bool) -> None:
    from spec.keys import Keys
    from spec.transport import ZenohTransport

    keys = Keys(KEYS_RUN)
    counts = {"ok": 0, "wrong": 0}

    def check(key: str, payload: bytes) -> None:
        good = payload.split(b"|")[0] == key.encode()
        counts["ok" if good else "wrong"] += 1
        if not good and counts["wrong"] <= 3:
            print(f"receiver {ident}: on {key}: {payload[:48]!r}", file=sys.stderr, flush=True)

    with ZenohTransport(_config(endpoint, "client", shared_memory)) as transport:
        for key in (keys.hub_cmd(ident), keys.state(ident), keys.hub_status):
            transport.subscribe(key, check)
        while True:
            time.sleep(0.2)
            print(f"ok {counts['ok']} wrong {counts['wrong']}", flush=True)


def one_run(shared_memory: bool, drop: bool) -> list[int]:
    from deploy.launcher import free_port
    from spec.transport import ZenohTransport

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, str(Path(__file__).resolve())]
    flags = [*(["--shared-memory"] if shared_memory else []), *(["--drop"] if drop else [])]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    with ZenohTransport(_config(endpoint, "router", shared_memory)):
        receivers = [subprocess.Popen([*me, "receive", endpoint, str(i), *flags], stdout=subprocess.PIPE,
                                      text=True, env=env) for i in range(RECEIVERS)]
        for receiver in receivers:
            assert receiver.stdout is not None
            receiver.stdout.readline()  # subscribed
        publisher = subprocess.Popen([*me, "publish", endpoint, "-", *flags], env=env)
        for _ in range(4):
            threading.Event().wait(0.5)
            for receiver in receivers[:RECEIVERS // 2]:
                os.kill(receiver.pid, signal.SIGSTOP)
            threading.Event().wait(3.0)
            for receiver in receivers[:RECEIVERS // 2]:
                os.kill(receiver.pid, signal.SIGCONT)
        threading.Event().wait(1.5)
        for proc in [*receivers, publisher]:
            proc.terminate()
        outputs = [receiver.communicate(timeout=30)[0] for receiver in receivers]
        publisher.wait(timeout=30)
    return [int([line for line in out.splitlines() if line.startswith("ok ")][-1].split()[3]) for out in outputs]


if __name__ == "__main__":
    args = sys.argv[1:]
    shared, dropping = "--shared-memory" in args, "--drop" in args
    if args and args[0] == "publish":
        publish(args[1], shared, dropping)
    elif args and args[0] == "receive":
        receive(args[1], args[2], shared)
    else:
        runs = int(args[args.index("--runs") + 1]) if "--runs" in args else 3
        for run in range(runs):
            print(f"run {run + 1}: wrong payloads per receiver {one_run(shared, dropping)}", flush=True)
