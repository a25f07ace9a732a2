"""`backhoe config show | check`: the resolved configuration, or every error found in it."""

from __future__ import annotations

import argparse
import sys

from daemon.cli._common import add_machine_options, load_settings


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "config",
        help="show or check the resolved configuration",
        description="Show the resolved machine configuration (defaults filled in, overrides "
        "applied) or check it. A bad file prints one line per problem, naming the file, table "
        "and key, and exits with status 2.",
    )
    actions = parser.add_subparsers(dest="config_action", metavar="ACTION", required=True)
    show = actions.add_parser("show", help="print the resolved configuration as commented TOML")
    add_machine_options(show)
    show.set_defaults(func=_show)
    check = actions.add_parser("check", help="validate the configuration; print every error found")
    add_machine_options(check)
    check.set_defaults(func=_check)


def _show(args: argparse.Namespace) -> int:
    from daemon.shared import settings
    from daemon.shared.settings_schema import to_toml

    resolved = load_settings(args)
    source = args.machine or str(settings.DEFAULT_MACHINE_FILE)
    header = f"backhoe resolved configuration from {source}"
    if args.overrides:
        header += "\nwith --set " + " ".join(args.overrides)
    sys.stdout.write(to_toml(resolved, header=header))
    return 0


def _check(args: argparse.Namespace) -> int:
    from daemon.shared import settings

    load_settings(args)
    print(f"{args.machine or settings.DEFAULT_MACHINE_FILE}: ok")
    return 0
