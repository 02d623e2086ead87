"""``mission scenarios`` and ``mission scenario show NAME``."""

from __future__ import annotations

import argparse

from mission.scenario import builtin_names, load_scenario


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_list)

    p = sub.add_parser("scenario", help="inspect a scenario")
    inner = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    show = inner.add_parser("show", help="print a scenario as TOML (loads back identically)")
    show.add_argument("name", help="built-in name (paper:static-1, ...) or a TOML file path")
    show.set_defaults(func=_show)


def _list(args: argparse.Namespace) -> int:
    for ref in builtin_names():
        s = load_scenario(ref)
        print(f"{ref:18s} {s.description}")
    return 0


def _show(args: argparse.Namespace) -> int:
    print(load_scenario(args.name).to_toml(), end="")
    return 0
