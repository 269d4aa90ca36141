"""The `rakc` argument parser: every command, its options and its example (docs/CLI.md).

Each command names the function that runs it as ``"MODULE:FUNCTION"`` (``func``); the parser
imports none of them, so ``rakc status`` loads no numpy, and :func:`rakcd.cli.main.main` imports
the one module the command needs (the CLI's dispatch).

Each command's epilog is an ``example:`` section that tests/e2e/test_cli_help_examples.py runs against a
daemon: ``  $ CMD  # comment`` lines are commands (``exit N`` in the comment: the exit status
they must have, else 0), the lines after one its output, compared by shape (ids, times, paths,
numbers and upper-case words are placeholders; ``...`` is any text, alone on a line any number
of lines), ``  # text`` lines are prose. Write only what a real run prints.
"""
from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import Any

from rakcd.client import DEFAULT_SOCKET, ENV_INSTANCE, ENV_SOCKET
from rakcd.cli.common import _finite_float, _Parser, _positive_float

#: The signature of `add`: (name, help, example, parents, func "MODULE:FUNCTION", **kw) -> parser.
AddFn = Callable[..., argparse.ArgumentParser]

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



class _Version(argparse.Action):
    """``--version``: the installed package's version, read only when asked (importlib.metadata
    scans every installed distribution: tens of ms on each start of rakc otherwise)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        import importlib.metadata

        try:
            version = importlib.metadata.version("rakcd")
        except importlib.metadata.PackageNotFoundError:
            version = "unknown"
        parser.exit(message=f"rakc {version}\n")


def build_parser() -> argparse.ArgumentParser:
    """The whole `rakc` argument parser (also used to generate docs and completions)."""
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
    p.add_argument("--version", action=_Version, nargs=0, help="show the program's version number and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def add(name: str, help_: str, example: str, parents: Sequence[argparse.ArgumentParser] = (),
            func: str | None = None, **kw: Any) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_[0].upper() + help_[1:] + ".",
                            epilog="example:\n" + example,
                            formatter_class=argparse.RawDescriptionHelpFormatter,
                            parents=[common, *parents], **kw)
        sp.set_defaults(func=func)
        return sp

    _job_commands(add, js, follow)
    _view_commands(add, sub, js)
    _replay_command(add, js)
    _live_commands(add)
    _offline_commands(add)
    return p


def _job_commands(add: AddFn, js: argparse.ArgumentParser, follow: argparse.ArgumentParser) -> None:
    """Jobs and motion: upload, list, jobs, start, stop, estop, hold, resume, reset, movej."""
    sp = add("upload", "send a job file (YAML job or CSV of time-stamped samples) to the daemon",
             "  $ rakc upload examples/ex1_case_a_100ms.yaml\n  jc38b1ff1b9c\n"
             "  $ rakc upload examples/ex1_case_a_100ms.yaml --start --follow   # run it and watch\n"
             "  r20261218T124153-004\n  ...\n  run r20261218T124153-004 ended: completed, 1500 cycles\n"
             "  $ rakc upload examples/rakcd.yaml   # not a job: the line and key (exit 4)\n"
             "  rakc: examples/rakcd.yaml:4: baud: unknown key (allowed: controller, ...)\n"
             "  # Prints the job id (the same file gives the same id; with --start: the run id).\n"
             "  # --follow implies --start. The files a YAML job refers to (samples: file:,\n"
             "  # robot: FILE) are sent with it.",
             (js, follow), "rakcd.cli.jobs:cmd_upload")
    sp.add_argument("file", metavar="FILE", help="job file: .yaml/.yml (job) or .csv (samples)")
    sp.add_argument("--name", help="name of the job (default: the file name without extension)")
    sp.add_argument("--format", choices=("yaml", "csv"), help="file format (default: from the extension)")
    sp.add_argument("--start", action="store_true", help="start the job right after the upload")

    sp = add("list", "list the uploaded jobs",
             "  $ rakc list\n"
             "  JOB           NAME              UPLOADED              DURATION  ROBOT\n"
             "  jc38b1ff1b9c  ex1_case_a_100ms  2026-12-18T12:39:28Z  3.00 s    puma562_extra_link\n"
             "  ...\n  $ rakc list -q   # ids only\n  jc38b1ff1b9c\n  ...",
             (js,), "rakcd.cli.jobs:cmd_list")
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the job ids")

    sp = add("jobs", "manage uploaded jobs: 'rakc jobs rm ID...' deletes them (runs keep their "
             "records)", "  $ rakc upload examples/ex1_case_a_never.yaml\n  jf971d1c9dd1\n"
             "  $ rakc jobs rm jf971d1c9dd1\n  deleted jf971d1c9dd1 (ex1_case_a_never)",
             (js,), "rakcd.cli.jobs:cmd_jobs")
    sp.add_argument("action", choices=("rm", "delete"), help="rm (or delete): remove the jobs")
    sp.add_argument("job_ids", metavar="JOB", nargs="+", help="job id from 'rakc list'")

    sp = add("start", "start an uploaded job (the arm moves)",
             "  $ rakc start jc38b1ff1b9c --follow    # and watch it to the end\n"
             "  r20261218T124153-004\n  ...\n  run r20261218T124153-004 ended: completed, 1500 cycles\n"
             "  # Without --follow it prints the run id and returns.",
             (js, follow), "rakcd.cli.jobs:cmd_start")
    sp.add_argument("job_id", metavar="JOB", help="job id from 'rakc upload' or 'rakc list'")
    sp.add_argument("--approach", action="store_true",
                    help="first move the arm to the job's start (its start_deg, or joints where its first "
                         "target is) by a joint move within half the joints' limits, then run the job")

    add("stop", "end the running motion smoothly (the rate ramps to 0, then the run ends)",
        "  $ rakc stop   # nothing moving: nothing to do\n"
        "  $ rakc start jc38b1ff1b9c && rakc stop   # the run ends 'stopped'\n  r20261218T124153-004",
        (js,), "rakcd.cli.jobs:cmd_simple")
    add("estop", "emergency stop: ESTOP to the servo at once (its brakes stop the arm), a fault "
        "latched until reset", "  $ rakc estop\n  $ rakc status | head -1   # FAULT until reset\n"
        "  state:      FAULT  (cause: ESTOP)\n  $ rakc reset", (js,), "rakcd.cli.jobs:cmd_simple")
    add("hold", "pause the running motion smoothly (resume continues it)",
        "  $ rakc hold   # nothing moving: refused (exit 4)\n"
        "  rakc: hold refused (BAD_STATE): cannot hold: state is IDLE (nothing is moving)\n  ...\n"
        "  $ rakc start jc38b1ff1b9c && rakc hold && rakc resume\n  r20261218T124153-004",
        (js,), "rakcd.cli.jobs:cmd_simple")
    add("resume", "continue a held motion",
        "  $ rakc resume   # only a held run resumes (exit 4)\n"
        "  rakc: resume refused (BAD_STATE): cannot resume: state is IDLE (only a held run resumes)\n"
        "  ...", (js,), "rakcd.cli.jobs:cmd_simple")
    add("reset", "clear a latched FAULT (the servo is reset and re-enabled; the daemon goes IDLE)",
        "  $ rakc estop\n  $ rakc status   # exit 5\n  state:      FAULT  (cause: ESTOP)\n  ...\n"
        "  $ rakc reset\n  $ rakc status | head -1\n  state:      IDLE  (cause: RESET)",
        (js,), "rakcd.cli.jobs:cmd_simple")

    sp = add("speed", "set the speed override of jobs, PERCENT of their own speed (1-100)",
             "  $ rakc speed 50   # the running job slows to half speed smoothly, and so do later ones\n"
             "  speed 50 %\n  $ rakc speed 100", (js,), "rakcd.cli.jobs:cmd_speed")
    sp.add_argument("percent", metavar="PERCENT", type=_positive_float, help="1-100")

    sp = add("movej", "move the joints to DEG... (degrees) with a smooth (cycloidal) joint move",
             "  $ rakc movej -40 -20 -5 0 50 0 --duration 2 --follow   # watch it\n"
             "  r20261218T124022-002\n  ...\n  run r20261218T124022-002 ended: completed, 1000 cycles\n"
             "  $ rakc movej -45 -20 -5 0 50 0 --duration 2   # back; prints the run id\n"
             "  r20261218T124147-003",
             (js, follow), "rakcd.cli.jobs:cmd_movej")
    sp.add_argument("joints_deg", metavar="DEG", nargs="+", type=_finite_float,
                    help="target angle of each joint, degrees")
    sp.add_argument("--duration", "-d", metavar="S", type=_positive_float, required=True,
                    help="duration of the move, seconds")


def _view_commands(add: AddFn, sub: Any, js: argparse.ArgumentParser) -> None:
    """What the daemon knows and offline tools: status, watch, runs, telemetry, report, sim, demo."""
    add("metrics", "print the daemon's Prometheus metrics (the text node-exporter scrapes)",
        "  $ rakc metrics | grep rakcd_state\n  # HELP rakcd_state the daemon's state (1: current)\n  ...",
        (), "rakcd.cli.status:cmd_metrics")
    add("status", "show the daemon's state, the arm's joints, the run and loop statistics",
        "  $ rakc status\n  state:      IDLE  (cause: MOTION_DONE)\n"
        "  link:       /dev/ttyUSB0  connected  servo: sim-puma 0.1 (PUMA 560 emulator)\n"
        "  joints:       -45.00   -20.00    -5.00     0.00    50.00     0.00  deg\n  ...\n"
        "  $ rakc status --json | jq .state\n  \"IDLE\"\n"
        "  # Exit status 5 when the daemon is in FAULT.",
        (js,), "rakcd.cli.status:cmd_status")

    sp = add("watch", "live view: state, progress bar, tracking error and loop statistics",
             "  $ rakc watch --until-done     # no run going: at once, the latest run's outcome\n"
             "  12:50:01 state=IDLE cycles=53977 late_p99_us=303 late_max_us=13030 overruns_1ms=179 bad_frames=0\n"
             "  rakc: no run is going; the latest, r20261218T124153-004, ended: completed\n"
             "  # 'rakc watch' redraws in place until Ctrl-C; piped, it prints key=value lines;\n"
             "  # --until-done during a run follows it to its end (exit 5 if it faults).",
             (), "rakcd.cli.status:cmd_watch")
    sp.add_argument("--until-done", action="store_true",
                    help="exit when the current run ends, 5 if it faults; with no run going, "
                    "at once with the latest run's outcome")
    sp.add_argument("--interval", metavar="S", type=_positive_float, default=None,
                    help="seconds between updates (default 0.2 on a terminal, 1 when piped)")
    sp.add_argument("--json", action="store_true", help="one JSON object per update")

    sp = add("runs", "list the runs (finished and current) with their outcome",
             "  $ rakc runs\n"
             "  RUN                   JOB           NAME              STARTED               CYCLES  OUTCOME\n"
             "  r20261218T123948-001  jc38b1ff1b9c  ex1_case_a_100ms  2026-12-18T12:39:48Z  1500    completed\n"
             "  ...",
             (js,), "rakcd.cli.status:cmd_runs")
    sp.add_argument("-q", "--quiet", action="store_true", help="print only the run ids")

    sp = add("telemetry", "fetch a run's telemetry: a summary, or every row as CSV",
             "  $ rakc telemetry last   # summary (a job run: the tracking error per component)\n"
             "  run r20261218T124153-004: 1500 rows, 43 columns\n  time:    0.002 .. 3.000 s\n"
             "  columns: wall_s, cycle, t, rate, q_cmd_1, ...\n  ...\n"
             "  (write every row with: rakc telemetry r20261218T124153-004 --csv FILE)\n"
             "  $ rakc telemetry last --csv run.csv\n"
             "  $ rakc telemetry last --csv - | head -1 | cut -c1-30\n  wall_s,cycle,t,rate,q_cmd_1,q_\n"
             "  $ rakc telemetry last --mcap run.mcap\n"
             "  run.mcap: 1500 rows of run r20261218T124153-004 as MCAP (open it in Foxglove or PlotJuggler)",
             (js,), "rakcd.cli.telemetry:cmd_telemetry")
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last'")
    sp.add_argument("--csv", metavar="FILE", help="write every row as CSV to FILE ('-' for stdout)")
    sp.add_argument("--mcap", metavar="FILE", help="write every row as MCAP to FILE (channels "
                    "for Foxglove and PlotJuggler; needs the mcap extra)")
    sp.add_argument("--rosbag", metavar="DIR", help="write the run as a ROS 2 bag in the new "
                    "directory DIR (MCAP storage, CDR: the ROS 2 bridge's topics; needs the ros2 "
                    "extra; docs/ROS2.md)")
    sp.add_argument("--job", metavar="FILE", help="the run's job file: names the posture rows "
                    "and gives their units (mm, deg) in the summary")

    sp = add("report", "make the report figures of a run (the plots of 'rakc sim --plot')",
             "  $ rakc report last --out report\n"
             "  report/desired_actual.png\n  report/errors.png\n  ...\n"
             "  # A job run's figures name its posture rows (from the run record, or --job FILE);\n"
             "  # the paper's runs also get report/paper/figNN.png (the paper's figures 3-17).",
             (), "rakcd.cli.telemetry:cmd_report")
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
    sp.set_defaults(func="rakcd.cli.sim:cmd_sim")

    sp = add("demo", "start sim-puma and rakcd in a temporary directory, run an example job, report",
             "  $ rakc demo\n  ...\n"
             "  # What 'make demo' runs: prints the tracking error per posture component in mm\n"
             "  # and the loop statistics; exit status non-zero if the run fails.",
             (), "rakcd.cli.demo:cmd_demo")
    sp.add_argument("--job", metavar="FILE", default=None,
                    help="job file to run (default: examples/ex1_case_a_100ms.yaml)")
    sp.add_argument("--keep", metavar="DIR", default=None,
                    help="keep the daemon's state (uploads, telemetry, logs) in DIR")
    sp.add_argument("--json", action="store_true", help="print the summary as JSON")


def _live_commands(add: AddFn) -> None:
    """The keyboard's live mode: jog and teach."""
    sp = add("jog", "jog the joints or the tool with the keyboard (live mode), showing the "
             "live status", _JOG_EXAMPLE, (), "rakcd.cli.jog:cmd_jog")
    _jog_options(sp)

    sp = add("teach", "jog the arm and record waypoints (key p) into a job file that "
             "'rakc upload' accepts", _TEACH_EXAMPLE, (), "rakcd.cli.teach:cmd_teach")
    sp.add_argument("file", metavar="FILE", help="job file to write (.yaml)")
    sp.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    sp.add_argument("--move-speed-deg-s", type=float, default=30.0, metavar="DEG_S",
                    help="peak joint speed of the taught job's moves, deg/s (default 30)")
    sp.add_argument("--min-leg-s", type=float, default=0.5, metavar="S",
                    help="shortest move between two waypoints, seconds (default 0.5)")
    sp.add_argument("--form", choices=("joints", "waypoints"), default="joints",
                    help="joints: joint moves through the measured joints (default); waypoints: one Cartesian "
                         "waypoints segment through the tool's poses (the paths extra: pip install 'rakcd[paths]')")
    sp.add_argument("--blend-mm", type=float, default=20.0, metavar="MM",
                    help="--form waypoints: blend radius at the inner waypoints, mm (default 20; at most half "
                         "of either leg; 0 stops at each)")
    sp.add_argument("--move-speed-mm-s", type=float, default=100.0, metavar="MM_S",
                    help="--form waypoints: the tool's largest speed, mm/s (default 100)")
    sp.add_argument("--move-accel-mm-s2", type=float, default=500.0, metavar="MM_S2",
                    help="--form waypoints: the tool's largest acceleration, mm/s^2 (default 500)")
    sp.add_argument("--move-angular-speed-deg-s", type=float, default=45.0, metavar="DEG_S",
                    help="--form waypoints: the tool's largest angular speed, deg/s (default 45)")
    _jog_options(sp)


def _jog_options(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--tool", action="store_true", help="start in tool mode (x y z rx ry rz)")
    sp.add_argument("--speed-deg-s", type=float, default=10.0, metavar="DEG_S",
                    help="joint (and tool rotation) jog speed, deg/s (default 10)")
    sp.add_argument("--speed-mm-s", type=float, default=20.0, metavar="MM_S",
                    help="tool jog speed, mm/s (default 20)")
    sp.add_argument("--latch", action="store_true",
                    help="a key press keeps the jog going for --hold seconds, renewed by the key's repeat "
                         "(the default is a deadman: it stops 70 ms after the key's last repeat)")
    sp.add_argument("--repeat-delay", type=float, default=0.6, metavar="S",
                    help="the terminal's delay before it repeats a held key: how long a single press "
                         "moves (default 0.6)")
    sp.add_argument("--frame", choices=("base", "tool"), default="base",
                    help="tool-mode jogs along the base's axes (default) or the tool's; key o toggles")
    sp.add_argument("--hold", type=float, default=0.6, metavar="S",
                    help="seconds a key press keeps the jog going (key repeat renews it; "
                    "default 0.6)")


def _replay_command(add: AddFn, js: argparse.ArgumentParser) -> None:
    """Replay a recorded run through the core."""
    sp = add("replay", "replay a recorded job run through the controller core and compare its "
             "set-points bit for bit (reads the state directory)", _REPLAY_EXAMPLE,
             (js,), "rakcd.cli.replay:cmd_replay")
    sp.add_argument("run_id", metavar="RUN", help="run id from 'rakc runs', or 'last' (the "
                    "newest job run)")
    sp.add_argument("--state-dir", metavar="DIR", default=None,
                    help="the daemon's state directory (default $RAKCD_STATE_DIR, else "
                    "/var/lib/rakcd/NAME with -i NAME, else $STATE_DIRECTORY or /var/lib/rakcd)")


def _offline_commands(add: AddFn) -> None:
    """Offline tools: sweep a job's parameters, the job files' JSON Schema."""
    sp = add("sweep", "run a grid or a Monte Carlo of offline simulations of a job (gains, T_J, "
             "trigger thresholds, start poses, model error) and write one table", _SWEEP_EXAMPLE, (), "rakcd.cli.sweep:cmd_sweep")
    sp.add_argument("job", metavar="JOB", help="job file (.yaml, or .csv of samples)")
    sp.add_argument("--grid", action="append", default=[], metavar="NAME=V1,V2,...", help="a grid axis")
    sp.add_argument("--mc", action="append", default=[], metavar="NAME=LOW:HIGH", help="a Monte Carlo axis (uniform)")
    sp.add_argument("--samples", type=int, default=0, metavar="N", help="Monte Carlo draws (with --mc)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo draws (default 0)")
    sp.add_argument("--robot", help="robot for a CSV job (default puma562_extra_link)")
    sp.add_argument("--workers", type=int, default=1, metavar="N", help="joblib processes on this machine (default 1)")
    sp.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler (tcp://HOST:8786), or local:N")
    sp.add_argument("--out", metavar="DIR", help="write sweep.csv, sweep.parquet (pyarrow) and summary.png to DIR")
    sp.add_argument("--json", action="store_true", help="print the rows as JSON (a list) instead of CSV")

    sp = add("schema", "print the JSON Schema of job files (for editors: docs/JOBS.md)", _SCHEMA_EXAMPLE,
             (), "rakcd.cli.schema:cmd_schema")
    sp.add_argument("--out", metavar="FILE", default=None, help="write it to FILE instead of stdout")
    sp.add_argument("--requests", action="store_true",
                    help="the control socket's request lines instead (docs/socket.schema.json)")


_JOG_EXAMPLE = """\
  $ rakc jog                      # q/a moves joint 1 +/-, w/s joint 2, ... m: tool mode
  jog joint | j1+ | 10 deg/s | NO_WARNING | -43.1 -20.0 -5.0 0.0 50.0 0.0 deg
  $ rakc jog --tool --speed-mm-s 20
  Keys: q/a w/s e/d r/f t/g y/h u/j (joint 1-7 or x y z rx ry rz), space stop, m mode,
  +/- speed, x or Ctrl-C quit (live mode ends: the arm stops smoothly)."""

_TEACH_EXAMPLE = """\
  $ rakc teach pick.yaml           # jog with q/a w/s ...; p records a waypoint; x quits
  jog joint | j2- | 10 deg/s | NO_WARNING | -45.0 -31.2 -5.0 0.0 50.0 0.0 deg | waypoint 2
  $ rakc upload pick.yaml --start --follow
  $ rakc teach path.yaml --form waypoints --blend-mm 30 --move-speed-mm-s 150   # Cartesian, blended
  $ rakc upload path.yaml"""

_REPLAY_EXAMPLE = """\
  $ rakc replay last   # the newest job run (state dir: --state-dir, $RAKCD_STATE_DIR, -i NAME)
  run r20261218T124153-004: 1500 cycles replayed (commanded feedback)
  set-points identical bit for bit
  $ rakc replay last --json | jq .identical
  true
  # A record that differs names its first cycle and the difference (exit 1):
  # set-points differ: first at row 881 (cycle 12721), joint 2: recorded 7.6452891007e-06 rad, ...
  # 1 of 1762 cycles differ; max |diff| 1e-09 rad (5.73e-08 deg)"""

_SWEEP_EXAMPLE = """\
  $ rakc sweep examples/ex1_case_a_100ms.yaml --grid tj_ms=20,50,100,never --grid kp=0,10 --out sweep/
  $ rakc sweep examples/ex1_case_a_100ms.yaml --mc perturb_deg=0:2 --mc start_offset_deg=0:5 --samples 40 \\
        --workers 2 --out mc/
  $ rakc sweep examples/ex1_case_a_100ms.yaml --grid tj_ms=50,100 --dask tcp://10.0.0.5:8786 --json
  Axes (user units): kp k0 alpha sigma gamma tj_ms event_mm_s event_deg_s start_offset_deg
  perturb_mm perturb_deg seed; --grid NAME=V1,V2,..., --mc NAME=LOW:HIGH with --samples N."""

_SCHEMA_EXAMPLE = """\
  $ rakc schema | head -3
  {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
  ...
  $ rakc schema --out job.schema.json   # what docs/job.schema.json holds
  # Point an editor at it from a job file's first line:
  # yaml-language-server: $schema=../docs/job.schema.json
  $ rakc schema --requests --out socket.schema.json   # the socket's requests (docs/SOCKET.md)"""
