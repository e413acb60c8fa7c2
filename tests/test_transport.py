import argparse
import threading
import time
from contextlib import contextmanager

import pytest

from deploy.launcher import free_port
from spec.errors import MtlplanError
from spec.keys import Keys
from spec.transport import (
    MemoryBus,
    MemoryTransport,
    ZenohTransport,
    add_connection_arguments,
    build_config,
    config_from_args,
)

KEYS = Keys("t")


class Inbox:
    def __init__(self):
        self.items = []
        self.cond = threading.Condition()

    def __call__(self, *item):
        with self.cond:
            self.items.append(item)
            self.cond.notify_all()

    def wait_for(self, count, timeout=30.0):  # returns as soon as the items are there
        deadline = time.monotonic() + timeout
        with self.cond:
            while len(self.items) < count and time.monotonic() < deadline:
                self.cond.wait(0.05)
            return list(self.items)


@contextmanager
def memory_pair():
    bus = MemoryBus()
    a, b = MemoryTransport(bus), MemoryTransport(bus)
    try:
        yield a, b
    finally:
        a.close()
        b.close()
        bus.stop()


@contextmanager
def zenoh_pair():
    # a client and the router it joins, as every mtlplan process joins the launcher's or the fleet's router
    # (a publisher *on* a router may see a match before the route is usable: the runtime never does that)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = ZenohTransport(build_config(listen=[endpoint], mode="router", multicast_scouting=False))
    client = ZenohTransport(build_config(connect=[endpoint], mode="client", multicast_scouting=False))
    try:
        yield client, router
    finally:
        client.close()
        router.close()


PAIRS = [pytest.param(memory_pair, id="memory"), pytest.param(zenoh_pair, id="zenoh")]


@pytest.mark.parametrize("pair", PAIRS)
def test_pubsub_liveliness_and_queries_behave_alike(pair):
    with pair() as (a, b):
        got, alive = Inbox(), Inbox()
        b.subscribe(KEYS.all_states, got)
        assert a.wait_matching(KEYS.state("1"), 5.0)
        a.publish(KEYS.state("1"), b"one")
        a.publish(KEYS.state("2"), b"two")
        a.publish(KEYS.regions, b"not for this subscriber")
        assert got.wait_for(2) == [(KEYS.state("1"), b"one"), (KEYS.state("2"), b"two")]

        token = b.declare_token(KEYS.alive("agent", "1"))
        a.subscribe_liveliness(KEYS.all_alive("agent"), alive, history=True)
        assert alive.wait_for(1)[0] == (KEYS.alive("agent", "1"), True)
        token.undeclare()
        assert alive.wait_for(2)[1] == (KEYS.alive("agent", "1"), False)

        b.queryable(KEYS.plan("1"), lambda key: b"plan of 1")
        b.queryable(KEYS.plan("2"), lambda key: None)
        time.sleep(0.2)
        assert a.query(KEYS.all_plans, 2.0) == [(KEYS.plan("1"), b"plan of 1")]


@pytest.mark.parametrize("pair", PAIRS)
def test_closing_drops_tokens_and_a_failing_callback_does_not_stop_delivery(pair):
    with pair() as (a, b):
        alive, got = Inbox(), Inbox()
        a.subscribe_liveliness(KEYS.all_alive(), alive, history=True)
        b.declare_token(KEYS.alive("hub", "hub"))
        assert alive.wait_for(1)[0][1] is True

        def explode(key, payload):
            raise RuntimeError("shell bug")

        a.subscribe(KEYS.regions, explode)
        a.subscribe(KEYS.regions, got)
        assert b.wait_matching(KEYS.regions, 5.0)
        b.publish(KEYS.regions, b"x")
        b.publish(KEYS.regions, b"y")
        assert [p for _, p in got.wait_for(2)] == [b"x", b"y"]
        b.close()
        assert alive.wait_for(2)[1] == (KEYS.alive("hub", "hub"), False)


def test_memory_transport_refuses_use_after_close():
    bus = MemoryBus()
    t = MemoryTransport(bus)
    t.close()
    with pytest.raises(MtlplanError, match="closed"):
        t.publish(KEYS.regions, b"")
    bus.stop()


def test_connection_flags_build_a_config_like_zenohs_tools():
    parser = argparse.ArgumentParser()
    add_connection_arguments(parser)
    args = parser.parse_args(["-e", "tcp/10.0.0.1:7447", "--connect", "tcp/10.0.0.2:7447",
                              "-l", "tcp/0.0.0.0:7448", "--mode", "client", "--no-multicast-scouting"])
    config = config_from_args(args)
    assert '"tcp/10.0.0.1:7447"' in config.get_json("connect/endpoints")
    assert '"tcp/0.0.0.0:7448"' in config.get_json("listen/endpoints")
    assert config.get_json("mode") == '"client"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("transport/link/tx/lease") == "1000"


def test_bad_endpoint_and_missing_config_file_are_clear_errors(tmp_path):
    with pytest.raises(MtlplanError, match="Endpoints must be of the form"):
        build_config(connect=["nonsense"])
    with pytest.raises(MtlplanError, match="does not exist"):
        build_config(config_file=tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: 'peer', nonsense: 3 }")
    with pytest.raises(MtlplanError, match="zenoh config"):
        build_config(config_file=bad)


def test_every_config_mtlplan_builds_keeps_zenohs_shared_memory_off(tmp_path):
    """With zenoh's shared memory on (its default) a receiver stalled for seconds may read another message's
    bytes (tests/stall_repro.py --shared-memory --drop), one cause of issue #13's wrong-key messages.  Every
    config mtlplan builds turns it off: the flags', a user's config file's (even one that turns it on), the
    run folder's for its processes and tools, and the launcher's router's."""
    import json

    import zenoh

    from deploy.rundir import client_config, router_config

    def shared_memory(config: zenoh.Config) -> bool:
        return bool(json.loads(config.get_json("transport/shared_memory/enabled")))

    assert shared_memory(zenoh.Config())  # zenoh's default: the test can tell
    plain, enabling = tmp_path / "plain.json5", tmp_path / "enabling.json5"
    plain.write_text('{ mode: "client" }')
    enabling.write_text('{ transport: { shared_memory: { enabled: true } } }')
    configs = [build_config(), build_config(config_file=plain), build_config(config_file=enabling),
               zenoh.Config.from_json5(json.dumps(client_config("tcp/127.0.0.1:7447", "secret"))),
               zenoh.Config.from_json5(json.dumps(router_config("tcp/127.0.0.1:7447", None)))]
    assert [shared_memory(c) for c in configs] == [False] * len(configs)

