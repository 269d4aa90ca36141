"""The ROS 2 bridge: the arm's state as ROS 2 topics over Cyclone DDS, and (opted in) MoveIt Servo's
command topics into live mode and jobs. Threads of the service process, never the loop's.

With ``ros2: true`` (docs/CONFIG.md, docs/ROS2.md) the service builds :class:`Bridge` before the
loop starts and starts its threads after. Its publisher thread reads the loop's status block (:meth:`.looplink.LoopLink.snapshot`,
the joints of the latest FEEDBACK and the latest set-point) every ``1 / ros2_rate_hz`` s and
writes, ``ns`` being ``ros2_namespace``:

==========================  =============================  =========================================
topic                       type                           what
==========================  =============================  =========================================
``/joint_states``           sensor_msgs/JointState         the servo's measured joints (rad)
``<ns>/joint_commands``     sensor_msgs/JointState         the latest set-point sent (rad)
``/tf``                     tf2_msgs/TFMessage             every joint of the arm's tree, from the
                                                           measured joints (base to tool)
``<ns>/status``             std_msgs/Int8                  the live status as MoveIt Servo's code
``/diagnostics``            diagnostic_msgs/DiagnosticArray once a second: loop timing, servo link,
                                                           storage
``/robot_description``      std_msgs/String                once, transient local: the URDF
==========================  =============================  =========================================

Each message is stamped with the wall clock when the status block was read (the FEEDBACK it
carries is at most one period and the link's round trip older). A topic nobody subscribes to
is not built nor written (the description excepted: it is latched for later subscribers).

With ``ros2_commands: true`` a second thread takes ``<ns>/delta_twist_cmds``
(geometry_msgs/TwistStamped), ``<ns>/delta_joint_cmds`` (control_msgs/JointJog) and
``<ns>/joint_trajectory`` (trajectory_msgs/JointTrajectory) and calls the control socket's own
handlers (:attr:`.service.Service.commands`, each request first held to its declared fields as
the socket's server does) with the arguments :mod:`.convert` makes of them:
``live_cmd`` (after a ``live_start`` when the daemon is IDLE) and ``upload`` + ``start``. So a ROS
command meets the same checks, limits, timeout and status codes as a socket client's; a refused
one is logged (the first of each kind, then counted in the diagnostics), never raised.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import numpy as np

from rakcd.core.robots import Robot
from rakcd.core.robots.tree import ArmTree
from rakcd.daemon.config.load import Config
from rakcd.daemon.requests import check_request
from rakcd.ipc.codes import RequestError
from rakcd.ipc.shm import F

try:  # the ros2 extra (cyclonedds): without it create() says so and the daemon runs on
    from rakcd.daemon.service.ros2 import convert, dds
    from rakcd.daemon.service.ros2 import msgs as M
    _missing: ImportError | None = None
except ImportError as exc:
    _missing = exc

log = logging.getLogger("rakcd.ros2")

Handler = Callable[[dict[str, Any]], dict[str, Any]]
#: the diagnostics' period (s)
DIAGNOSTICS_S = 1.0
#: free space of the state directory below which the storage diagnostic warns (MB)
LOW_SPACE_MB = 1000.0


class Bridge:
    """The DDS participant, its writers and readers, and the two threads (see module docstring)."""

    def __init__(self, cfg: Config, robot: Robot, n_servo: int, tree: ArmTree, description: str,
                 snapshot: Callable[[], np.ndarray | None], commands: dict[str, Handler]) -> None:
        """``snapshot``: the loop's status block (None before the loop runs); ``commands``: the
        socket's command table."""
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        self.cfg, self.robot, self.n_servo, self.tree = cfg, robot, n_servo, tree
        self.n = int(robot.n)
        self.names = convert.joint_names(robot.joint_names, n_servo)
        self.model_names = list(robot.joint_names)[:self.n]
        self._snapshot, self._commands = snapshot, commands
        self.period = 1.0 / float(cfg.ros2_rate_hz)
        ns = cfg.ros2_namespace
        self.domain, self.dp = dds.participant(int(cfg.ros2_domain_id))

        def writer(name: str, kind: type, qos: Any) -> Any:
            return DataWriter(self.dp, Topic(self.dp, dds.dds_topic(name), kind), qos=qos)

        self.w_joints = writer("/joint_states", M.JointState, dds.DEFAULT)
        self.w_commanded = writer(dds.under(ns, "joint_commands"), M.JointState, dds.DEFAULT)
        self.w_tf = writer("/tf", M.TFMessage, dds.DEFAULT)
        self.w_status = writer(dds.under(ns, "status"), M.Int8, dds.DEFAULT)
        self.w_diag = writer("/diagnostics", M.DiagnosticArray, dds.DEFAULT)
        self.w_description = writer("/robot_description", M.String, dds.LATCHED)
        self.w_description.write(M.String(data=description))
        self.published = 0            # joint states written (to a subscriber)
        self.refused: dict[str, int] = {}   # commands refused, by kind
        self.accepted = 0
        self.superseded = 0           # twists and jogs replaced by a newer one before they were taken
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._publish_main, name="ros2-pub", daemon=True)]
        self.readers: dict[str, Any] = {}
        if cfg.ros2_commands:
            from cyclonedds.sub import DataReader

            for key, name, kind, qos in (
                    ("twist", dds.under(ns, "delta_twist_cmds"), M.TwistStamped, dds.SENSOR_DATA),
                    ("jog", dds.under(ns, "delta_joint_cmds"), M.JointJog, dds.SENSOR_DATA),
                    ("trajectory", dds.under(ns, "joint_trajectory"), M.JointTrajectory, dds.DEFAULT)):
                self.readers[key] = DataReader(self.dp, Topic(self.dp, dds.dds_topic(name), kind),
                                               qos=qos)
            self._threads.append(threading.Thread(target=self._command_main, name="ros2-cmd",
                                                  daemon=True))
        log.info("ROS 2 bridge: domain %d (%s), /joint_states /tf /robot_description "
                 "/diagnostics %s/status at %g Hz; commands %s", cfg.ros2_domain_id,
                 dds.config_source(), ns.rstrip("/"), cfg.ros2_rate_hz,
                 f"on {ns.rstrip('/')}/delta_twist_cmds, delta_joint_cmds, joint_trajectory"
                 if cfg.ros2_commands else "off (ros2_commands: false)")

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.ident is not None:       # started (a loop that never came up: not)
                t.join(2.0)
        log.info("ROS 2 bridge stopped: %d joint states published, %d commands taken "
                 "(%d superseded by a newer one), refused %s", self.published, self.accepted,
                 self.superseded, self.refused or "none")

    # ------------------------------------------------------------------ publishing

    def _publish_main(self) -> None:
        next_t = time.monotonic()
        next_diag = next_t
        failed = False
        while not self._stop.is_set():
            try:
                self._publish_once()
                if time.monotonic() >= next_diag:
                    next_diag += DIAGNOSTICS_S
                    if _wanted(self.w_diag):
                        self.w_diag.write(self.diagnostics())
                failed = False
            except Exception as exc:  # noqa: BLE001 - the bridge never stops the service
                if not failed:
                    log.error("ROS 2 bridge: publishing failed: %s (retrying)", exc)
                failed = True
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < -self.period:      # fell behind (a host stall): no burst to catch up
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def _publish_once(self) -> None:
        """One tick: each topic that has a subscriber (a message nobody reads is not built:
        cyclonedds' Python serialiser is most of the bridge's cost)."""
        f = self._snapshot()
        if f is None:
            return
        t_ns = time.time_ns()
        base = len(F)
        if f[F["q_meas_valid"]]:
            q = f[base:base + self.n_servo]
            if _wanted(self.w_joints):
                self.w_joints.write(convert.joint_state(t_ns, self.names, q))
                self.published += 1
            if _wanted(self.w_tf):
                self.w_tf.write(convert.tf_message(t_ns, self.tree, q[:self.n]))
        if f[F["q_cmd_valid"]] and _wanted(self.w_commanded):
            qc = f[base + self.n_servo:base + 2 * self.n_servo]
            self.w_commanded.write(convert.joint_state(t_ns, self.names, qc))
        if _wanted(self.w_status):
            live = int(f[F["live_status"]]) if f[F["run_serial"]] and f[F["live_status"]] >= 0 \
                else None
            self.w_status.write(M.Int8(data=convert.moveit_status(live)))

    def diagnostics(self) -> M.DiagnosticArray:
        """The loop's timing, the servo link and the state directory's storage (the ``storage``
        block: ERROR while a write fails, WARN under 1000 MB free or after telemetry rows were
        dropped), from the socket's ``status`` answer (levels: OK 0, WARN 1, ERROR 2)."""
        st = self._call("status", {})
        loop = st.get("loop") or {}
        link = st.get("link") or {}
        late = loop.get("lateness_us") or {}

        def kv(d: dict[str, Any]) -> list[M.KeyValue]:
            return [M.KeyValue(key=k, value=str(v)) for k, v in d.items()]

        fault = st.get("state") == "FAULT"
        loop_level = 2 if fault else (1 if loop.get("deadlines_skipped") else 0)
        loop_msg = f"state {st.get('state')} ({st.get('cause')})" + (
            f": {st['fault'].get('message')}" if fault and st.get("fault") else "")
        timing = {"cycles": loop.get("cycles"), "period_us": loop.get("period_us"),
                  "lateness_p50_us": late.get("median"), "lateness_p99_us": late.get("p99"),
                  "lateness_max_us": late.get("max"),
                  "overruns_over_1ms": loop.get("overruns_over_1ms"),
                  "deadlines_skipped": loop.get("deadlines_skipped"),
                  "compute_p99_us": (loop.get("compute_us") or {}).get("p99")}
        connected = bool(link.get("connected"))
        link_vals = {"port": link.get("port"), "phase": link.get("phase"),
                     "servo": link.get("servo_identity"), "link_losses": link.get("link_losses"),
                     "missed_feedback": loop.get("missed_feedback"),
                     "bad_frames": loop.get("bad_frames")}
        store = st.get("storage") or {}
        dropped = int(loop.get("telemetry_rows_dropped") or 0)
        failing = store.get("failing") or []
        free_mb = store.get("free_mb")
        storage_level = 2 if failing else (
            1 if dropped or (free_mb is not None and free_mb < LOW_SPACE_MB) else 0)
        storage = {"state_dir": self.cfg.state_dir, "state": store.get("state"),
                   "free_mb": free_mb, "rows_lost": store.get("rows_lost"),
                   "telemetry_rows_dropped": dropped,
                   **{f"failing_{f.get('what')}": f"{f.get('error')} (since {f.get('since')})"
                      for f in failing}}
        bridge = {"published": self.published, "commands_accepted": self.accepted,
                  "commands_superseded": self.superseded,
                  **{f"refused_{k}": v for k, v in self.refused.items()}}
        hw = str(link.get("servo_identity") or self.cfg.port)
        status = [
            M.DiagnosticStatus(level=loop_level, name="rakcd: loop", message=loop_msg,
                               hardware_id=hw, values=kv(timing)),
            M.DiagnosticStatus(level=0 if connected else 2, name="rakcd: servo link",
                               message="connected" if connected else f"not connected ({link.get('phase')})",
                               hardware_id=hw, values=kv(link_vals)),
            M.DiagnosticStatus(level=storage_level, name="rakcd: storage",
                               message="ok" if storage_level == 0 else (
                                   "degraded: " + ", ".join(str(f.get("what")) for f in failing)
                                   if failing else "low space or telemetry rows dropped"),
                               hardware_id=hw, values=kv(storage)),
            M.DiagnosticStatus(level=0, name="rakcd: ros2 bridge", message="ok", hardware_id=hw,
                               values=kv(bridge)),
        ]
        return M.DiagnosticArray(header=M.Header(stamp=M.stamp(time.time_ns()), frame_id=""),
                                 status=status)

    # ------------------------------------------------------------------ commands

    def _command_main(self) -> None:
        from cyclonedds.core import ReadCondition, SampleState, ViewState, InstanceState, WaitSet
        from cyclonedds.util import duration

        ws = WaitSet(self.dp)
        mask = SampleState.NotRead | ViewState.Any | InstanceState.Any
        conds = {k: ReadCondition(r, mask) for k, r in self.readers.items()}
        for c in conds.values():
            ws.attach(c)
        while not self._stop.is_set():
            ws.wait(duration(milliseconds=100))
            for key, reader in self.readers.items():
                try:
                    samples = reader.take(32)
                except Exception as exc:  # noqa: BLE001
                    self._refuse(key, f"cannot read: {exc}")
                    continue
                if key in ("twist", "jog") and len(samples) > 1:
                    self.superseded += len(samples) - 1
                    samples = samples[-1:]    # the newest replaces the older, as in the loop
                for s in samples:
                    if getattr(s, "sample_info", None) is not None and not s.sample_info.valid_data:
                        continue
                    self._command(key, s)

    def _command(self, key: str, msg: Any) -> None:
        try:
            if key == "twist":
                self._live(convert.twist_request(msg, self.tree.base, self.tree.tool))
            elif key == "jog":
                self._live(convert.jog_request(msg, self.model_names))
            else:
                args = convert.trajectory_job(msg, self.model_names, "ros2 joint_trajectory")
                job = self._call("upload", args)
                self._call("start", {"job_id": job["job_id"]})
                log.info("ROS 2 bridge: joint_trajectory of %d points started as job %s",
                         len(msg.points), job["job_id"])
            self.accepted += 1
        except convert.CommandRefused as exc:
            self._refuse(key, str(exc))
        except RequestError as exc:
            self._refuse(key, f"{exc.code.name}: {exc.message}")

    def _live(self, args: dict[str, Any]) -> None:
        """``live_cmd``; when no live session runs and the daemon is IDLE, ``live_start`` first."""
        try:
            self._call("live_cmd", args)
        except RequestError as exc:
            if exc.code.name != "BAD_STATE" or self._call("status", {}).get("state") != "IDLE":
                raise
            started = self._call("live_start", {})
            log.info("ROS 2 bridge: live mode started for the ROS 2 commands (run %s)",
                     started.get("run_id"))
            self._call("live_cmd", args)

    def _call(self, cmd: str, args: dict[str, Any]) -> dict[str, Any]:
        """A request as the control socket serves it: held to the command's declared fields
        (:func:`rakcd.daemon.requests.check_request`), then its handler."""
        check_request(cmd, args)
        return self._commands[cmd](args)

    def _refuse(self, key: str, why: str) -> None:
        self.refused[key] = self.refused.get(key, 0) + 1
        if self.refused[key] == 1 or self.refused[key] % 1000 == 0:
            log.warning("ROS 2 bridge: %s command refused (%d so far): %s", key,
                        self.refused[key], why)


def _wanted(writer: Any) -> bool:
    """Whether a writer has a matched subscriber (a C call, ~1 us)."""
    return writer.get_publication_matched_status().current_count > 0


def create(cfg: Config, robot: Robot, n_servo: int, snapshot: Callable[[], np.ndarray | None],
           commands: dict[str, Handler]) -> Bridge | None:
    """The bridge of the ``ros2`` setting, its participant, writers and readers made (its
    threads not started: :meth:`Bridge.start`), or None (off; or the extra is missing or DDS
    cannot start: logged, the daemon runs without it)."""
    if not cfg.ros2:
        return None
    if _missing is not None:
        log.error("ros2 is set but cyclonedds is not installed (pip install 'rakcd[ros2]'): %s; "
                  "running without the ROS 2 bridge", _missing)
        return None
    try:
        from rakcd.io.description import describe

        tree, text = describe(cfg.robot, robot)
        return Bridge(cfg, robot, n_servo, tree, text, snapshot, commands)
    except ImportError as exc:
        log.error("ros2 is set but cyclonedds is not installed (pip install 'rakcd[ros2]'): %s; "
                  "running without the ROS 2 bridge", exc)
    except Exception as exc:  # noqa: BLE001 - DDS that cannot start must not stop the daemon
        log.error("ROS 2 bridge could not start: %s; running without it", exc)
    return None
