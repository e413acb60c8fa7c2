import pytest
import zenoh

from spec.errors import WireError
from spec.keys import Keys, parse_key


def test_every_key_round_trips_through_parse():
    keys = Keys("demo")
    cases = {
        keys.regions: ("regions", None, None),
        keys.state("3"): ("state", "3", None),
        keys.env_cmd: ("env_cmd", None, None),
        keys.plan("a-1"): ("plan", "a-1", None),
        keys.control("a_1"): ("control", "a_1", None),
        keys.hub_cmd("7"): ("hub_cmd", "7", None),
        keys.hub_status: ("hub_status", None, None),
        keys.alive("agent", "2"): ("alive", "2", "agent"),
    }
    for key, (kind, ident, role) in cases.items():
        assert key.startswith("mtlplan/@v1/demo/")
        parsed = keys.parse(key)
        assert (parsed.run, parsed.kind, parsed.ident, parsed.role) == ("demo", kind, ident, role)


def test_wildcards_match_their_keys_and_never_another_version():
    keys = Keys("demo")
    assert zenoh.KeyExpr(keys.all_states).intersects(keys.state("5"))
    assert zenoh.KeyExpr(keys.all_plans).intersects(keys.plan("5"))
    assert not zenoh.KeyExpr(keys.all_plans).intersects(keys.control("5"))
    assert zenoh.KeyExpr(keys.everything).intersects(keys.alive("hub", "hub"))
    other_version = keys.state("5").replace("@v1", "@v2")
    assert not zenoh.KeyExpr("mtlplan/*/demo/**").intersects(keys.state("5"))
    assert not zenoh.KeyExpr(keys.everything).intersects(other_version)


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x" * 65, "$x", "a b"])
def test_bad_names_are_rejected(bad):
    with pytest.raises(WireError, match="not a valid name"):
        Keys("demo").state(bad)
    with pytest.raises(WireError):
        Keys(bad)


@pytest.mark.parametrize("key, problem", [
    ("other/@v1/demo/env/regions", "not an mtlplan key"),
    ("mtlplan/@v2/demo/env/regions", "protocol version"),
    ("mtlplan/@v1/demo/env/nothing", "matches no mtlplan key shape"),
    ("mtlplan/@v1/demo/alive/robot/1", "unknown liveliness role"),
    ("mtlplan/@v1/demo/agent/1/plan/extra", "matches no"),
])
def test_foreign_keys_are_rejected(key, problem):
    with pytest.raises(WireError, match=problem):
        parse_key(key)


def test_key_of_another_run_is_rejected():
    with pytest.raises(WireError, match="belongs to run 'other'"):
        Keys("demo").parse(Keys("other").regions)


def test_a_bad_name_typed_by_a_user_is_a_usage_error_and_one_read_from_the_wire_a_wire_error():
    from deploy.client import resolve_target
    from spec.errors import UsageError, WireError
    from spec.keys import check_name

    with pytest.raises(UsageError, match="run name 'bad!name' is not a valid name"):
        resolve_target("bad!name", endpoint="tcp/127.0.0.1:7447")
    with pytest.raises(WireError, match="process id 'x y' is not a valid name"):
        check_name("process id", "x y")
