"""``mtlplan certs DIR --hosts H ...``: a CA, router and per-host credentials with ready zenoh configs."""
from __future__ import annotations

import argparse
from pathlib import Path

from deploy.security import DEFAULT_DAYS, DEFAULT_PORT, create_fleet


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "certs", help="generate TLS certificates, passwords and zenoh configs for a secured fleet",
        description="Create (or reuse) a certificate authority in DIR/ca, a router certificate in DIR/router and "
                    "one client certificate and password per host in DIR/hosts/HOST, each folder with a ready "
                    "zenoh.json5 for --config (mutual TLS + user/password). Copy each folder to its machine; "
                    "keep DIR/ca/ca-key.pem on the admin machine only. Needs the openssl command.",
    )
    parser.add_argument("directory", type=Path, metavar="DIR", help="folder to write into (created if missing)")
    parser.add_argument("--hosts", nargs="+", required=True, metavar="HOST",
                        help="one name per machine that joins the run (robots, the hub's and env's machines)")
    parser.add_argument("--router", action="append", default=[], metavar="ADDRESS",
                        help="name or IP address clients use to reach the router (repeatable; the first one "
                             "goes into the host configs; default: localhost)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"router TLS port (default {DEFAULT_PORT})")
    parser.add_argument("--days", type=int, default=DEFAULT_DAYS,
                        help=f"certificate validity in days (default {DEFAULT_DAYS})")
    parser.add_argument("--install-dir", metavar="PATH",
                        help="folder each machine will hold its files in (default: where they are written)")
    parser.add_argument("--force", action="store_true",
                        help="replace existing host and router certificates and passwords (the CA is kept)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    fleet = create_fleet(args.directory, args.hosts, args.router or ["localhost"], port=args.port,
                         days=args.days, install_dir=args.install_dir, force=args.force)
    router_state = "issued" if fleet.router_issued else "kept (use --force to reissue)"
    print(f"CA        {fleet.ca.certificate}  (keep {fleet.ca.private_key.name} off the fleet)")
    print(f"router    {fleet.router_dir}  {router_state}")
    print(f"          mtlplan router --config {fleet.router_dir / 'zenoh.json5'}")
    for host, folder in fleet.host_dirs.items():
        print(f"host      {host:<12} {folder}")
    first = next(iter(fleet.host_dirs.values()))
    print(f"on each host: mtlplan agent|hub|env ... --config {first.parent}/HOST/zenoh.json5")
    return 0
