"""`tracker calibrate WHAT ...`: one subcommand per calibration, each in its own module.

A module ``tracker/app/calibrate_<name>.py`` that defines ``COMMANDS`` — a dict of
subcommand name → (help, add_arguments(parser), run(args) → exit code) — is found here
by name, so adding a calibration touches no shared file. Every command writes nothing
when it fails and reports bad input as one line, exit 2 (:class:`tracker.errors.InputError`).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil

import tracker.app


def _modules() -> list:
    names = sorted(
        m.name
        for m in pkgutil.iter_modules(tracker.app.__path__)
        if m.name.startswith("calibrate_")
    )
    return [importlib.import_module(f"tracker.app.{n}") for n in names]


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``calibrate`` and its subcommands on the top-level subparsers ``sub``."""
    cal = sub.add_parser("calibrate", help="make the calibration files the daemon needs")
    what = cal.add_subparsers(dest="what", required=True, metavar="WHAT")
    for module in _modules():
        for name, (help_, add_arguments, run) in module.COMMANDS.items():
            p = what.add_parser(name, help=help_)
            add_arguments(p)
            p.set_defaults(func=run)
