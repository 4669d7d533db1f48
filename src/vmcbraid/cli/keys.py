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
    from ..telemetry.curve import new_keypair  # needs pyzmq: only this command does

    public, secret = new_keypair(args.dir, args.name)
    print(f"public key: {public}")
    print(f"secret key: {secret}  (keep it on this machine only)")
    print()
    print("station: vmcbraid station listen --curve-secret station.key_secret --curve-admit DIR_OF_MODULE_KEYS")
    print("module:  copy its NAME.key into the station's DIR_OF_MODULE_KEYS; give the node the station's .key")
    return 0
