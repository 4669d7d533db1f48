"""``vmcbraid keys new NAME``: make a CurveZMQ key pair for a module or the station."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "keys",
        help="CurveZMQ keys for encrypted, authenticated telemetry",
        description="CurveZMQ keys for encrypted, authenticated telemetry (see docs/telemetry.md).",
    )
    ksub = p.add_subparsers(dest="keys_command", metavar="SUBCOMMAND")
    np_ = ksub.add_parser(
        "new",
        help="make NAME.key (public) and NAME.key_secret (secret)",
        description=(
            "Make a key pair: NAME.key (public, give it away) and NAME.key_secret (keep it on this "
            "machine only; mode 0600). Never overwrites existing keys."
        ),
    )
    np_.add_argument("name", metavar="NAME", help="module id (e.g. RPN1) or 'station'")
    np_.add_argument("--dir", default="keys", help="folder to write into (default ./keys)")
    np_.set_defaults(handler=run_new)
    p.set_defaults(handler=lambda args: (p.print_help(), 2)[1])


def run_new(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..telemetry.curve import new_keypair  # needs pyzmq: only this command does

    public, secret = new_keypair(args.dir, args.name)
    print(f"public key: {public}")
    print(f"secret key: {secret}  (keep it on this machine only)")
    print()
    folder = Path(args.dir)
    station_public = folder / "station.key"
    if args.name == "station":
        print(f"station: vmcbraid station listen --curve-secret {secret} --curve-admit admitted")
        print(f"         (admitted/ holds the admitted modules' public keys, e.g. cp {folder / 'RPN1.key'} admitted/)")
        print(f"modules: give each node {public} (--curve-server)")
    else:
        print(
            f"station: mkdir -p admitted && cp {public} admitted/   (the folder of --curve-admit; "
            f"the file name {Path(public).name} admits it as {args.name} only)"
        )
        print(
            f"module:  vmcbraid node run ... --station tcp://STATION-PC:5556 --curve-secret {secret} "
            f"--curve-server {station_public}"
        )
    return 0
