"""`rakc sim`: simulate a job offline with the controller core (no daemon, no servo)."""
from __future__ import annotations

import argparse

from rakcd.cli.common import LocalError


def cmd_sim(args: argparse.Namespace) -> int:
    try:
        from rakcd.simulate import sim_main
    except ImportError as exc:
        raise LocalError(f"sim needs rakcd.simulate: {exc}") from None
    return int(sim_main(list(args.sim_args)))
