"""`arsquad sitl <autopilot>`: arsquad's physics serving a real autopilot's SITL.

Each backend is a module with `add_parser(subparsers)` registering its sub-verb; add a backend
by adding its module name to BACKENDS. Nothing heavy is imported here (the CLI builds its parser
without pymavlink); each backend imports its machinery inside its command function.
"""

from __future__ import annotations

import argparse
import importlib

BACKENDS = ("bridge.sitl.px4_cli", "bridge.sitl.ardupilot_cli")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the `sitl` verb and its sub-verbs on an argparse subparsers object."""
    p = subparsers.add_parser(
        "sitl",
        help="run arsquad's physics as a real autopilot's simulator (PX4, ...)",
        description="Run arsquad's physics as the simulator of a real autopilot's SITL (see bridge/sitl/README.md).",
    )
    subs = p.add_subparsers(dest="autopilot", metavar="AUTOPILOT", required=True)
    for name in BACKENDS:
        importlib.import_module(name).add_parser(subs)
    return p
