"""``vmcbraid node install-service`` and ``vmcbraid station install-service``: systemd units.

The units restart the program whenever it stops (``Restart=always``, 2 s later) and stop it
with SIGTERM, on which both the node and the station finish what they are doing (the node
its current iteration) and exit; docs/pi.md explains. ``vmcbraid/data/systemd/*.service``
are the units rendered with the documented defaults (a test keeps them equal).

Both units are confined (:data:`CONFINEMENT`): the file system read-only but for the folders
the command writes (``ReadWritePaths=``, found by parsing the command with the real parser),
no capabilities, no new privileges, a private /tmp, Internet and local sockets only, the
system calls of ``@system-service`` without ``@privileged``; the station gets no devices at
all, the node only GPIO, SPI and I²C (:data:`NODE_DEVICES`). ``systemd-analyze security
--offline=true`` rates them 1.3 (station) and 1.7 (node). ``--name`` follows systemd's
unit-name rules (:func:`unit_name`).
"""

from __future__ import annotations

import argparse
import contextlib
import getpass
import io
import os
import re
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..model import ConfigError
from ._args import address, module_id, port

UNIT_DIR = "/etc/systemd/system"
DEFAULT_EXEC = "/home/pi/vmcbraid-venv/bin/vmcbraid"
NODE_DEFAULTS = {
    "genome": "/etc/vmcbraid/genome.toml",
    "wiring": "/etc/vmcbraid/wiring.toml",
    "state": "/var/lib/vmcbraid/state.json",
    "log": "/var/lib/vmcbraid/log",
}
STATION_DEFAULTS = {"endpoint": "tcp://*:5556", "csv": "/var/lib/vmcbraid-station/station.csv"}
SHIPPED_STATION = "tcp://station.local:5556"
"""The ``--station`` of the shipped node unit (the station PC's name on the network)."""
_USER = re.compile(r"^[A-Za-z_][A-Za-z0-9_.-]{0,31}$")
UNIT_NAME_MAX = 255
"""The longest unit file name systemd takes (``NAME.service``)."""
_UNIT_NAME = re.compile(r"\A[A-Za-z0-9_.:][A-Za-z0-9_.:-]*\Z")
CONFINEMENT = (
    "NoNewPrivileges=yes",
    "CapabilityBoundingSet=",
    "AmbientCapabilities=",
    "ProtectSystem=strict",
    "ProtectHome=read-only",
    "PrivateTmp=yes",
    "PrivateMounts=yes",
    "ProtectKernelTunables=yes",
    "ProtectKernelModules=yes",
    "ProtectKernelLogs=yes",
    "ProtectControlGroups=yes",
    "ProtectClock=yes",
    "ProtectHostname=yes",
    "ProtectProc=invisible",
    "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK",
    "RestrictNamespaces=yes",
    "RestrictRealtime=yes",
    "RestrictSUIDSGID=yes",
    "LockPersonality=yes",
    "RemoveIPC=yes",
    "KeyringMode=private",
    "UMask=0027",
    "SystemCallArchitectures=native",
    "SystemCallFilter=@system-service",
    "SystemCallFilter=~@privileged",
    "SystemCallErrorNumber=EPERM",
)
"""The sandbox of both units (systemd.exec(5)); the devices follow per unit."""
STATION_DEVICES = ("PrivateDevices=yes", "DevicePolicy=closed", "PrivateUsers=yes")
"""The station reads no device, and sees no other user."""
NODE_DEVICES = (
    "DevicePolicy=closed",
    "DeviceAllow=char-gpiochip rw",
    "DeviceAllow=/dev/gpiomem rw",
    "DeviceAllow=char-spi rw",
    "DeviceAllow=char-i2c rw",
)
"""The node's devices: the GPIO chips (lgpio), /dev/gpiomem (RPi.GPIO), spidev (the
MCP3008), i2c-dev (the LIS3DH); nothing else."""


def unit_name(name: str) -> str:
    """The unit's file name for ``--name`` (``NAME`` or ``NAME.service``): systemd's unit-name
    characters (letters, digits, ``_ . : -``, not first ``-``), at most :data:`UNIT_NAME_MAX`
    characters with ``.service``; no path, no template (``@``), no space or control character."""
    base = name.removesuffix(".service")
    if not base or not _UNIT_NAME.match(base) or len(base) + len(".service") > UNIT_NAME_MAX:
        shown = repr(name if len(name) <= 40 else name[:40] + "...")
        raise ConfigError(
            f"expected a unit name: letters, digits, '_', '.', ':' and '-' (not first), at most "
            f"{UNIT_NAME_MAX - len('.service')} characters, found {shown}",
            key="--name",
        )
    return base + ".service"


_PLAIN = re.compile(r"^[A-Za-z0-9_@%+=:,./*-]+$")


def quote(arg: str) -> str:
    """One argument of ``ExecStart=`` as systemd reads it back.

    ``%`` (specifiers) and ``$`` (variables) are doubled; an argument with spaces or quotes
    is put in double quotes with ``\\`` and ``"`` escaped. Control characters are refused.
    """
    if any(ord(c) < 32 or ord(c) == 127 for c in arg):
        raise ConfigError(f"{arg!r}: control characters cannot go into a systemd unit", key="ExecStart")
    arg = arg.replace("%", "%%").replace("$", "$$")
    if arg and _PLAIN.match(arg):
        return arg
    return '"' + arg.replace("\\", "\\\\").replace('"', '\\"') + '"'


@dataclass
class Unit:
    """A rendered unit: its file name and text."""

    name: str
    text: str


def _exec_lines(argv: Sequence[str]) -> str:
    """``ExecStart=`` with the program and its first word on one line, then an option (and
    its value) per continuation line."""
    words = [quote(a) for a in argv]
    head, rest = words[:3], words[3:]
    while rest and rest[0].startswith("-") and (len(rest) == 1 or rest[1].startswith("-")):
        head.append(rest.pop(0))  # leading switches (--quiet) stay on the first line
    groups: list[list[str]] = []
    for w in rest:
        if w.startswith("-") or not groups:
            groups.append([w])
        else:
            groups[-1].append(w)
    lines = [" ".join(head)] + ["    " + " ".join(g) for g in groups]
    return "ExecStart=" + " \\\n".join(lines)


def render_unit(
    description: str,
    user: str,
    group: str | None,
    argv: Sequence[str],
    supplementary: Sequence[str] = (),
    after_network: bool = True,
    on_stop: str = "its current step",
    *,
    writable: Sequence[str] = (),
    devices: Sequence[str] = STATION_DEVICES,
    workdir: str | None = None,
) -> str:
    """The text of a service unit running ``argv`` as ``user``, confined (:data:`CONFINEMENT`
    and ``devices``), with the folders ``writable`` and the working folder ``workdir``.

    ``on_stop`` says what the program finishes on SIGTERM before it exits (the unit's comment).
    """
    if not _USER.match(user):
        raise ConfigError(f"expected a user name (letters, digits, _ . -), found {user!r}", key="--user")
    if group is not None and not _USER.match(group):
        raise ConfigError(f"expected a group name (letters, digits, _ . -), found {group!r}", key="--group")
    if not os.path.isabs(argv[0]):
        raise ConfigError(f"expected the absolute path of the vmcbraid program, found {argv[0]!r}", key="--exec")
    lines = [
        f"# {description}: written by 'vmcbraid {argv[1]} install-service' (see docs/pi.md).",
        "[Unit]",
        f"Description={description}",
    ]
    if after_network:
        lines += ["After=network-online.target", "Wants=network-online.target"]
    lines += ["", "[Service]", "Type=exec", f"User={user}"]
    if group:
        lines.append(f"Group={group}")
    if supplementary:
        lines.append("SupplementaryGroups=" + " ".join(supplementary))
    if workdir:
        lines.append("WorkingDirectory=" + _path_value(workdir))
    lines += [
        _exec_lines(argv),
        "Environment=PYTHONUNBUFFERED=1",
        "# restart after a crash, a kill -9 or any other exit; the program resumes from its files",
        "Restart=always",
        "RestartSec=2",
        f"# SIGTERM ends the program after what it is doing ({on_stop})",
        "KillSignal=SIGTERM",
        "TimeoutStopSec=20",
        "# confined: read-only system but for the folders it writes, no privileges, only its devices",
        *CONFINEMENT,
        *devices,
    ]
    folders = [
        w for w in dict.fromkeys(writable) if not any(w != o and w.startswith(o.rstrip("/") + "/") for o in writable)
    ]
    if folders:
        lines.append("ReadWritePaths=" + " ".join(quote(w) for w in folders))
    lines += [
        "",
        "[Install]",
        "WantedBy=multi-user.target",
    ]
    return "\n".join(lines) + "\n"


def _path_value(path: str) -> str:
    """A path as the value of a one-path key (``WorkingDirectory=``): ``%`` doubled."""
    if any(ord(c) < 32 or ord(c) == 127 for c in path):
        raise ConfigError(f"{path!r}: control characters cannot go into a systemd unit", key="WorkingDirectory")
    return path.replace("%", "%%")


def _check_command(argv: Sequence[str], parser: argparse.ArgumentParser) -> argparse.Namespace:
    """Parse ``argv[1:]`` with the real command-line parser (``vmcbraid``'s, handed in by the
    command line as ``args.root_parser``): a bad option is refused now, not when systemd starts
    the unit; the parsed options tell which folders it writes."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return parser.parse_args(list(argv[1:]))
    except SystemExit:
        message = (err.getvalue().strip().splitlines() or ["invalid options"])[-1]
        message = message.split(": error: ", 1)[-1]
        raise ConfigError(f"the unit's command 'vmcbraid {' '.join(argv[1:3])}' would not start: {message}") from None


def default_user() -> str:
    """The user who ran ``sudo``, else the current user."""
    return os.environ.get("SUDO_USER") or getpass.getuser()


def default_exec() -> str:
    """The ``vmcbraid`` program of this installation (next to the running Python)."""
    here = Path(sys.executable).parent / "vmcbraid"
    if here.exists():
        return str(here.absolute())
    found = shutil.which("vmcbraid")
    if found:
        return str(Path(found).absolute())
    raise ConfigError("cannot find the vmcbraid program; give its absolute path with --exec", key="--exec")


def _abs(path: str) -> str:
    return os.path.abspath(os.path.expanduser(path))


def node_unit(args: argparse.Namespace) -> Unit:
    """The node's unit from the options of ``vmcbraid node install-service``."""
    exe = args.exec or default_exec()
    argv = [
        exe,
        "node",
        "run",
        "--quiet",
        "--genome",
        _abs(args.genome),
        "--wiring",
        _abs(args.wiring),
        "--state",
        _abs(args.state),
        "--log",
        _abs(args.log),
    ]
    if args.module:
        from ..model.ids import check_module_id

        argv += ["--module", check_module_id(args.module, key="--module")]
    if args.station:
        argv += ["--station", args.station]
    if (args.curve_secret is None) != (args.curve_server is None):
        raise ConfigError("CURVE needs both --curve-secret and --curve-server", key="--curve-secret")
    if args.curve_secret:
        if not args.station:
            raise ConfigError("--curve-secret needs --station", key="--curve-secret")
        argv += ["--curve-secret", _abs(args.curve_secret), "--curve-server", _abs(args.curve_server)]
    argv += list(args.extra or [])
    name = unit_name(args.name)
    run = _check_command(argv, args.root_parser)
    state_dir = os.path.dirname(_abs(run.state))
    text = render_unit(
        "vmc-braid module runtime (VMC loop)",
        args.user or default_user(),
        args.group,
        argv,
        supplementary=("gpio", "spi", "i2c"),
        on_stop="the node: the current iteration",
        writable=[state_dir, _abs(run.log)],
        devices=NODE_DEVICES,
        workdir=state_dir,  # lgpio makes its notification pipes in the working folder
    )
    return Unit(name, text)


def station_unit(args: argparse.Namespace) -> Unit:
    """The station's unit from the options of ``vmcbraid station install-service``."""
    exe = args.exec or default_exec()
    argv = [exe, "station", "listen", "--endpoint", args.endpoint, "--csv", _abs(args.csv)]
    if args.connectivity:
        argv += ["--connectivity", _abs(args.connectivity)]
    if args.curve_secret:
        argv += ["--curve-secret", _abs(args.curve_secret)]
    if args.curve_admit:
        argv += ["--curve-admit", _abs(args.curve_admit)]
    if args.dashboard:
        argv += ["--dashboard", "--dashboard-host", args.dashboard_host, "--dashboard-port", str(args.dashboard_port)]
    argv += list(args.extra or [])
    name = unit_name(args.name)
    run = _check_command(argv, args.root_parser)
    written = [_abs(p) for p in (run.csv, run.state) if p and not (p == run.csv and run.no_csv)]
    text = render_unit(
        "vmc-braid station (telemetry, station CSV, growth advice)",
        args.user or default_user(),
        args.group,
        argv,
        on_stop="the station: a last CSV row, then its files closed",
        writable=[os.path.dirname(p) for p in written],
        devices=STATION_DEVICES,
    )
    return Unit(name, text)


def _common(p: argparse.ArgumentParser, name: str) -> None:
    p.add_argument("--user", help="the user the service runs as (default: the user who ran sudo, else you)")
    p.add_argument("--group", help="its group (default: the user's own)")
    p.add_argument(
        "--exec", metavar="PATH", help="absolute path of the vmcbraid program (default: the one of this installation)"
    )
    p.add_argument(
        "--name",
        default=name,
        help=f"unit name: letters, digits, _ . : - (not first), at most 247 characters (default {name})",
    )
    p.add_argument(
        "--output", default=UNIT_DIR, metavar="DIR", help=f"folder the unit is written to (default {UNIT_DIR})"
    )
    p.add_argument("--dry-run", action="store_true", help="print the unit, write nothing")
    p.add_argument(
        "extra",
        nargs="*",
        metavar="-- OPTION",
        help="after '--': further options of the command, e.g. -- --l-max 8 --decoder paper",
    )


def register_node(nsub: argparse._SubParsersAction) -> None:
    p = nsub.add_parser(
        "install-service",
        help="write the systemd unit that starts the node at boot and restarts it",
        description=(
            "Write a systemd unit that runs 'vmcbraid node run' at boot as USER, restarts it 2 s after any exit "
            "(it resumes from its state file) and stops it with SIGTERM (it finishes the current iteration). "
            "Run with sudo, then: sudo systemctl daemon-reload && sudo systemctl enable --now NAME. The options "
            "of the node are checked before anything is written."
        ),
    )
    p.add_argument(
        "--genome",
        default=NODE_DEFAULTS["genome"],
        metavar="G.toml",
        help=f"genome file (default {NODE_DEFAULTS['genome']})",
    )
    p.add_argument(
        "--wiring",
        default=NODE_DEFAULTS["wiring"],
        metavar="W.toml",
        help=f"wiring file (default {NODE_DEFAULTS['wiring']})",
    )
    p.add_argument(
        "--state",
        default=NODE_DEFAULTS["state"],
        metavar="S.json",
        help=f"state file (default {NODE_DEFAULTS['state']})",
    )
    p.add_argument(
        "--log", default=NODE_DEFAULTS["log"], metavar="DIR", help=f"CSV log folder (default {NODE_DEFAULTS['log']})"
    )
    p.add_argument(
        "--module",
        type=module_id,
        metavar="ID",
        help="module id (default: the node's own: the state file's, else the host name)",
    )
    p.add_argument(
        "--station",
        metavar="ENDPOINT",
        type=address(example="tcp://STATION:5556"),
        help="the station's ZeroMQ endpoint, tcp://HOST:PORT with port 1..65535, e.g. tcp://station.local:5556 (default: none)",
    )
    p.add_argument("--curve-secret", metavar="FILE", help="this module's NAME.key_secret (CurveZMQ)")
    p.add_argument("--curve-server", metavar="FILE", help="the station's public .key file (CurveZMQ)")
    _common(p, "vmcbraid-node")
    p.set_defaults(handler=install_node)


def register_station(ssub: argparse._SubParsersAction) -> None:
    p = ssub.add_parser(
        "install-service",
        help="write the systemd unit that starts 'station listen' at boot and restarts it",
        description=(
            "Write a systemd unit that runs 'vmcbraid station listen' at boot as USER, restarts it 2 s after any "
            "exit (the CSV is appended to, gaps are reported across restarts) and stops it with SIGTERM. Run with "
            "sudo, then: sudo systemctl daemon-reload && sudo systemctl enable --now NAME."
        ),
    )
    p.add_argument(
        "--endpoint",
        type=address(bind=True, example="tcp://*:5556"),
        default=STATION_DEFAULTS["endpoint"],
        help=f"where to listen, tcp://HOST:PORT with port 1..65535 (default {STATION_DEFAULTS['endpoint']})",
    )
    p.add_argument(
        "--csv",
        default=STATION_DEFAULTS["csv"],
        metavar="FILE",
        help=f"station CSV (default {STATION_DEFAULTS['csv']})",
    )
    p.add_argument("--connectivity", metavar="FILE", help="hand-kept connectivity file")
    p.add_argument("--curve-secret", metavar="FILE", help="the station's NAME.key_secret: turns CURVE on")
    p.add_argument("--curve-admit", metavar="DIR", help="folder of admitted module public keys")
    p.add_argument("--dashboard", action="store_true", help="also serve the dashboard")
    p.add_argument("--dashboard-host", default="0.0.0.0", help="dashboard address (default 0.0.0.0: the lab network)")
    p.add_argument("--dashboard-port", type=port(), default=8050, help="dashboard port 1..65535 (default 8050)")
    _common(p, "vmcbraid-station")
    p.set_defaults(handler=install_station)


def _notes(paths: Sequence[tuple[str, str]]) -> list[str]:
    out = []
    for path, hint in paths:
        if not os.path.exists(path):
            out.append(f"note: {path} does not exist yet ({hint})")
    return out


def _install(unit: Unit, args: argparse.Namespace, notes: list[str]) -> int:
    if (args.user or default_user()) == "root":
        notes = notes + [
            "note: the service would run as root; give the user it should run as with --user (e.g. --user pi)"
        ]
    for n in notes:
        print(n, file=sys.stderr)
    if args.dry_run:
        sys.stdout.write(unit.text)
        print(f"dry run: {Path(args.output) / unit.name} not written", file=sys.stderr)
        return 0
    from ..files import write_output

    target = Path(args.output) / unit.name
    try:
        write_output(target, unit.text, key="--output")
    except ConfigError as exc:
        raise ConfigError(
            f"cannot write the unit ({exc.message}); run with sudo, or --dry-run to print it",
            source=exc.source,
            key=exc.key,
        ) from None
    name = unit.name.removesuffix(".service")
    print(f"wrote {target}")
    print(f"next: sudo systemctl daemon-reload && sudo systemctl enable --now {name}   (logs: journalctl -u {name} -f)")
    return 0


def install_node(args: argparse.Namespace) -> int:
    unit = node_unit(args)
    state_dir = os.path.dirname(_abs(args.state))
    notes = _notes(
        [
            (_abs(args.genome), f"vmcbraid node init {os.path.dirname(_abs(args.genome))}"),
            (_abs(args.wiring), f"vmcbraid node init {os.path.dirname(_abs(args.wiring))}"),
            (state_dir, f"sudo mkdir -p {state_dir} && sudo chown {args.user or default_user()} {state_dir}"),
        ]
    )
    return _install(unit, args, notes)


def install_station(args: argparse.Namespace) -> int:
    unit = station_unit(args)
    folder = os.path.dirname(_abs(args.csv))
    notes = _notes([(folder, f"sudo mkdir -p {folder} && sudo chown {args.user or default_user()} {folder}")])
    return _install(unit, args, notes)
