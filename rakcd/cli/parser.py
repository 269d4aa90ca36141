"""The `rakc` argument parser: every command, its options and its example (docs/CLI.md)."""
from __future__ import annotations

import argparse
import importlib.metadata
from collections.abc import Callable, Sequence
from typing import Any

from rakcd.client import DEFAULT_SOCKET, ENV_INSTANCE, ENV_SOCKET
from rakcd.cli.common import _finite_float, _Parser, _positive_float
from rakcd.cli.demo import cmd_demo
from rakcd.cli.jobs import _simple, cmd_jobs, cmd_list, cmd_movej, cmd_start, cmd_upload
from rakcd.cli.runs import cmd_report, cmd_runs, cmd_status, cmd_telemetry, cmd_watch
from rakcd.cli.sim import cmd_sim

#: The signature of `add` handed to each command module's `register(add, parents)`.
AddFn = Callable[..., argparse.ArgumentParser]

#: Modules that declare commands of their own: each has `register(add, parents)` where
#: `parents` maps "common", "json" and "follow" to the shared option parsers. Add a command by
#: writing `rakcd/cli/NAME.py` with `register` and `cmd_NAME`, and naming it here.
COMMAND_MODULES: tuple[str, ...] = ("rakcd.cli.replay", "rakcd.cli.jog", "rakcd.cli.teach", "rakcd.cli.sweep")

_DESCRIPTION = """\
Drive the rakcd robot controller: upload jobs, start and stop runs, watch the arm, fetch
telemetry. rakc talks to the daemon over its control socket.

The socket is chosen by, in order: --socket PATH, -i NAME (/run/rakcd/NAME/rakcd.sock, the
socket of rakcd@NAME.service), $RAKCD_SOCKET, $RAKCD_INSTANCE, else /run/rakcd/rakcd.sock or,
when only one instance runs, that instance's socket.
"""

_EXIT_CODES = """\
exit status:
  0  success
  1  other error (a local file, an unexpected answer)
  2  usage error (bad arguments)
  3  rakcd is not reachable (not running, wrong socket, no permission, not answering)
  4  the daemon refused the request (its reason is printed on stderr)
  5  fault: the robot is in FAULT (status) or a followed run faulted
  130 interrupted (Ctrl-C; the robot keeps doing what it was told)

Run 'rakc COMMAND --help' for a command's options and an example. Manual: docs/CLI.md.
"""



def build_parser() -> argparse.ArgumentParser:
    """The whole `rakc` argument parser (also used to generate docs and completions)."""
    try:
        version = importlib.metadata.version("rakcd")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    common = argparse.ArgumentParser(add_help=False)
    g = common.add_argument_group("daemon selection")
    g.add_argument("--socket", metavar="PATH", default=argparse.SUPPRESS,
                   help=f"control socket of rakcd (env {ENV_SOCKET}; default {DEFAULT_SOCKET})")
    g.add_argument("-i", "--instance", metavar="NAME", default=argparse.SUPPRESS,
                   help=f"service instance: use /run/rakcd/NAME/rakcd.sock (env {ENV_INSTANCE})")
    g.add_argument("--timeout", metavar="S", type=_positive_float, default=argparse.SUPPRESS,
                   help="seconds to wait for each answer of the daemon (default 10)")
    g.add_argument("--no-color", action="store_true", default=argparse.SUPPRESS,
                   help="no ANSI colours (also: env NO_COLOR)")
    js = argparse.ArgumentParser(add_help=False)
    js.add_argument("--json", action="store_true", help="print the daemon's answer as JSON")
    follow = argparse.ArgumentParser(add_help=False)
    follow.add_argument("--follow", "-f", action="store_true",
                        help="show the live view until the run ends; exit 5 if it faults")
    follow.add_argument("--interval", metavar="S", type=_positive_float, default=None,
                        help="seconds between live-view updates (default 0.2 on a terminal, 1 when piped)")

    p = _Parser(prog="rakc", description=_DESCRIPTION, epilog=_EXIT_CODES,
                formatter_class=argparse.RawDescriptionHelpFormatter, parents=[common])
    p.add_argument("--version", action="version", version=f"rakc {version}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def add(name: str, help_: str, example: str, parents: Sequence[argparse.ArgumentParser] = (),
            func: Callable[[argparse.Namespace], int] | None = None, **kw: Any) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                            epilog="example:\n" + example,
                            formatter_class=argparse.RawDescriptionHelpFormatter,
                            parents=[common, *parents], **kw)
        sp.set_defaults(func=func)
        return sp

    sp = add("upload", "send a job file (YAML job or CSV of time-stamped samples) to the daemon",
             "  $ rakc upload examples/ex1_case_a_100ms.yaml\n  1\n"
             "  $ rakc upload examples/ex1_case_a_100ms.yaml --start --follow   # run it and watch\n"
             "  The daemon validates the file; an error names the line and field:\n"
             "  rakc: bad.yaml:7: tasks[0].gain: must be > 0\n"
             "  Prints the job id (with --start: the run id). --follow implies --start.\n"
             "  The files a YAML job refers to (samples: file:, robot: FILE) are sent with it.",
             (js, follow), cmd_upload)
    sp.add_argument("file", metavar="FILE", help="job file: .yaml/.yml (job) or .csv (samples)")
    sp.add_argument("--name", help="name of the job (default: the file name without extension)")
    sp.add_argument("--format", choices=("yaml", "csv"), help="file format (default: from the extension)")
    sp.add_argument("--start", action="store_true", help="start the job right after the upload")

    sp = add("list", "list the uploaded jobs", "  $ rakc list\n  JOB  NAME              UPLOADED             DURATION  ROBOT\n"
             "  1    ex1_case_a_100ms  2026-12-14 19:02:11  4.00 s    puma562\n  $ rakc list -q   # ids only",
             (js,), cmd_list)
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the job ids")

    sp = add("jobs", "manage uploaded jobs: 'rakc jobs rm ID...' deletes them (runs keep their "
             "records)", "  $ rakc jobs rm jc38b1ff1b9c\n  deleted jc38b1ff1b9c (ex1_case_a_100ms.yaml)",
             (js,), cmd_jobs)
    sp.add_argument("action", choices=("rm", "delete"), help="rm (or delete): remove the jobs")
    sp.add_argument("job_ids", metavar="JOB", nargs="+", help="job id from 'rakc list'")

    sp = add("start", "start an uploaded job (the arm moves)",
             "  $ rakc start 1\n  1\n  $ rakc start 1 --follow    # and watch it to the end",
             (js, follow), cmd_start)
    sp.add_argument("job_id", metavar="JOB", help="job id from 'rakc upload' or 'rakc list'")

    add("stop", "end the running motion smoothly (the rate ramps to 0, then the run ends)",
        "  $ rakc stop", (js,), _simple("stop"))
    add("estop", "emergency stop: ESTOP to the servo at once (its brakes stop the arm), a fault "
        "latched until reset", "  $ rakc estop\n  $ rakc reset", (js,), _simple("estop"))
    add("hold", "pause the running motion smoothly (resume continues it)", "  $ rakc hold\n  $ rakc resume",
        (js,), _simple("hold"))
    add("resume", "continue a held motion", "  $ rakc resume", (js,), _simple("resume"))
    add("reset", "clear a latched FAULT (the servo is reset and re-enabled; the daemon goes IDLE)",
        "  $ rakc status\n  state:      FAULT  (cause: servo_fault)\n  ...\n  $ rakc reset",
        (js,), _simple("reset"))

    sp = add("movej", "move the joints to DEG... (degrees) with a smooth (cycloidal) joint move",
             "  $ rakc movej 0 -45 180 0 45 90 --duration 3\n  2\n"
             "  $ rakc movej 0 0 0 0 0 0 --duration 3 --follow   # back home, watch it",
             (js, follow), cmd_movej)
    sp.add_argument("joints_deg", metavar="DEG", nargs="+", type=_finite_float,
                    help="target angle of each joint, degrees")
    sp.add_argument("--duration", "-d", metavar="S", type=_positive_float, required=True,
                    help="duration of the move, seconds")

    add("status", "show the daemon's state, the arm's joints, the run and loop statistics",
        "  $ rakc status\n  state:      IDLE  (cause: run_done)\n  link:       /dev/ttyUSB0  connected  servo: sim-puma\n"
        "  ...\n  $ rakc status --json | jq .state\n  Exit status 5 when the daemon is in FAULT.",
        (js,), cmd_status)

    sp = add("watch", "live view: state, progress bar, tracking error and loop statistics",
             "  $ rakc watch                  # redraws in place; Ctrl-C to quit\n"
             "  $ rakc watch --until-done     # quit when the current run ends (at once: none)\n"
             "  $ rakc watch | tee log.txt    # plain key=value lines when piped",
             (), cmd_watch)
    sp.add_argument("--until-done", action="store_true",
                    help="exit when the current run ends, 5 if it faults; with no run going, "
                    "at once with the latest run's outcome")
    sp.add_argument("--interval", metavar="S", type=_positive_float, default=None,
                    help="seconds between updates (default 0.2 on a terminal, 1 when piped)")
    sp.add_argument("--json", action="store_true", help="one JSON object per update")

    sp = add("runs", "list the runs (finished and current) with their outcome",
             "  $ rakc runs\n  RUN  JOB  NAME              STARTED              CYCLES  OUTCOME\n"
             "  1    1    ex1_case_a_100ms  2026-12-14 19:02:12  2000    done",
             (js,), cmd_runs)
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the run ids")

    sp = add("telemetry", "fetch a run's telemetry: a summary, or every row as CSV",
             "  $ rakc telemetry 1               # summary with the tracking error per component\n"
             "  $ rakc telemetry 1 --csv run1.csv\n  $ rakc telemetry 1 --csv - | head",
             (js,), cmd_telemetry)
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last'")
    sp.add_argument("--csv", metavar="FILE", help="write every row as CSV to FILE ('-' for stdout)")
    sp.add_argument("--mcap", metavar="FILE", help="write every row as MCAP to FILE (channels "
                    "for Foxglove and PlotJuggler; needs the mcap extra)")
    sp.add_argument("--job", metavar="FILE", help="the run's job file: names the posture rows "
                    "and gives their units (mm, deg) in the summary")

    sp = add("report", "make the report figures of a run (the plots of 'rakc sim --plot')",
             "  $ rakc report last --job examples/ex1_case_a_100ms.yaml --out report\n"
             "  report/errors.png\n  report/desired_actual.png\n  ...",
             (), cmd_report)
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last'")
    sp.add_argument("--out", "-o", metavar="DIR", required=True, help="directory for the figures")
    sp.add_argument("--job", metavar="FILE", help="the run's job file: names and units of the "
                    "posture rows for the error plots")

    sp = sub.add_parser("sim", help="simulate a job offline (no daemon); 'rakc sim --help' for options",
                        description="Simulate a job offline with the controller core (no daemon, no servo).",
                        epilog="example:\n  $ rakc sim examples/ex1_case_a_100ms.yaml --plot out/",
                        formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False)
    sp.add_argument("sim_args", nargs=argparse.REMAINDER, metavar="JOB [options]",
                    help="passed to the simulator")
    sp.set_defaults(func=cmd_sim)

    sp = add("demo", "start sim-puma and rakcd in a temporary directory, run an example job, report",
             "  $ rakc demo\n  (what 'make demo' runs; prints the tracking error per posture component in mm\n"
             "   and the loop statistics; exit status non-zero if the run fails)",
             (), cmd_demo)
    sp.add_argument("--job", metavar="FILE", default=None,
                    help="job file to run (default: examples/ex1_case_a_100ms.yaml)")
    sp.add_argument("--keep", metavar="DIR", default=None,
                    help="keep the daemon's state (uploads, telemetry, logs) in DIR")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")

    parents = {"common": common, "json": js, "follow": follow}
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(add, parents)
    return p
