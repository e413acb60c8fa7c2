"""A second host on this machine: a Linux network namespace joined to this one by a veth pair.

``mtlplan bench scale --hosts 2`` runs half of the agents "on another machine":
their processes start under ``ip netns exec NS`` (same pid: ``ip`` execs the
command after entering the namespace, so the launcher supervises them as any
other child) and reach the run's router, which listens on this side's end of
the pair, over the veth link only (the namespace has no other route).  Needs
root and ``ip`` from iproute2; :meth:`SecondHost.__enter__` says which is
missing.  Leaving the context deletes the namespace, and with it the pair.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

from spec.errors import MtlplanError

#: the pair's /30 subnets are 10.232.<k>.0/30 for a k drawn from the pid (one per bench process)
SUBNET_PREFIX = "10.232"


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=False)


class SecondHost:
    """The namespace ``mtlhost<pid>``; :attr:`address` is this side's end of the pair (the router listens there)."""

    def __init__(self) -> None:
        tag = os.getpid() % 100000
        self.namespace = f"mtlhost{tag}"
        self.here, self.there = f"mth{tag}a", f"mth{tag}b"
        self.subnet = f"{SUBNET_PREFIX}.{tag % 250}"
        self.address = f"{self.subnet}.1"
        self.remote_address = f"{self.subnet}.2"
        self._made = False

    def __enter__(self) -> SecondHost:
        if shutil.which("ip") is None:
            raise MtlplanError("--hosts 2 needs the `ip` tool (iproute2) to make a network namespace")
        if os.geteuid() != 0:
            raise MtlplanError("--hosts 2 needs root: it makes a network namespace and a veth pair")
        if self.subnet + "." in _ip("-4", "-o", "addr").stdout:
            raise MtlplanError(f"--hosts 2: the subnet {self.subnet}.0/30 is in use on this machine already")
        made = _ip("netns", "add", self.namespace)
        if made.returncode != 0:
            raise MtlplanError(f"--hosts 2: cannot make network namespace {self.namespace}: {made.stderr.strip()}")
        self._made = True
        steps = [
            ("link", "add", self.here, "type", "veth", "peer", "name", self.there),
            ("link", "set", self.there, "netns", self.namespace),
            ("addr", "add", f"{self.address}/30", "dev", self.here),
            ("-n", self.namespace, "addr", "add", f"{self.remote_address}/30", "dev", self.there),
            ("link", "set", self.here, "up"),
            ("-n", self.namespace, "link", "set", self.there, "up"),
            ("-n", self.namespace, "link", "set", "lo", "up"),
        ]
        for step in steps:
            done = _ip(*step)
            if done.returncode != 0:
                self.__exit__()
                raise MtlplanError(f"--hosts 2: `ip {' '.join(step)}` failed: {done.stderr.strip()}")
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._made:
            _ip("netns", "del", self.namespace)  # the pair goes with it
            _ip("link", "del", self.here)  # in case it never moved
            self._made = False

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the namespace (the same process: ``ip netns exec`` execs it)."""
        return ["ip", "netns", "exec", self.namespace, *argv]
