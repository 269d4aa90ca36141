"""The service process: everything a client causes, never on the real-time loop's time.

:class:`Service` composes the process from its parts, each owning its state:

- :class:`~.looplink.LoopLink`: the real-time process (:mod:`rakcd.daemon.loop.process`), its
  command channel and shared memory, and the **pump** thread that hears the loop's replies,
  events and log records and drains its telemetry ring every 20 ms;
- :class:`~.loopview.LoopView`: the loop's state, cause and fault as its events told;
- :class:`~.runs.Runs`: the runs being streamed, their records and telemetry files (CSV,
  MCAP, the live view);
- :class:`~.checkerpool.CheckerPool`: the checker process the uploads are checked in;
- :class:`~.store.Store`: the state directory (jobs, run records);
- :class:`~.storage.StorageHealth`: whether that directory takes the writes (``status``
  ``storage``);
- the command handlers by area (:mod:`.handlers`): jobs, motion, live, runs and telemetry,
  status, metrics; each given the parts it needs. :attr:`Service.commands` is the one table
  of the socket's commands, which the control socket (:mod:`.server`) dispatches through
  from its client threads.

The main thread handles signals and watches the loop process (:meth:`Service.watch`). The
loop never waits for this process. If this process dies, the loop stops the motion smoothly,
holds and exits; if the loop dies, ``status`` says so (FAULT, cause LOOP_DIED), the systemd
watchdog (pinged by the loop) lapses, and ``reset`` starts a new loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rakcd.daemon.config.load import Config
from rakcd.daemon.service.checkerpool import CheckerPool
from rakcd.daemon.service.gatelink import GateLink
from rakcd.daemon.service.handlers.jobs import JobCommands
from rakcd.daemon.service.handlers.live import LiveCommands
from rakcd.daemon.service.handlers.metrics import MetricsCommands
from rakcd.daemon.service.handlers.motion import MotionCommands
from rakcd.daemon.service.handlers.runs import RunCommands, TelemetryCommands
from rakcd.daemon.service.handlers.status import StatusCommands
from rakcd.daemon.service.looplink import LoopLink
from rakcd.daemon.service.loopview import LoopView
from rakcd.daemon.service.runs import Runs
from rakcd.daemon.service.server import Command
from rakcd.daemon.service.storage import StorageHealth
from rakcd.daemon.service.store import Store
from rakcd.daemon.service.telemetry.prometheus import DaemonCollector
from rakcd.io.robots import load_robot
from rakcd.rtsys.notify import Notifier


class Service:
    """The daemon's service half (one arm): its parts, and the socket's table of commands."""

    def __init__(self, cfg: Config, notifier: Notifier | None = None,
                 loop_nice: int | None = None, gate: GateLink | None = None) -> None:
        """``loop_nice``: the loop's nice value (the service lowers its own); ``gate``: the
        process serving stop / hold / estop apart (:mod:`.gatelink`), when configured."""
        self.cfg = cfg
        self.robot = load_robot(cfg.robot)
        self.n_servo = int(self.robot.servo_joints)
        self.store = Store(cfg.state_dir)
        self.storage = StorageHealth(Path(cfg.state_dir))
        self.view = LoopView(notifier if notifier is not None else Notifier())
        self.runs = Runs(cfg, self.robot.name, self.n_servo, self.store, self.storage)
        self.checker = CheckerPool(cfg.check_timeout_s)
        self.link = LoopLink(cfg, self.robot, self.n_servo, self.view, self.runs, self.checker,
                             gate, loop_nice)
        self.status = StatusCommands(cfg, self.robot.name, self.n_servo, self.link, self.view,
                                     self.runs, gate, self.storage)
        self.collector = DaemonCollector(self.link, self.view, self.status, gate)
        motion = MotionCommands(self.robot, self.n_servo, self.view, self.link, self.runs)
        jobs = JobCommands(cfg, self.n_servo, self.store, self.view, self.link, self.runs,
                           self.checker, self.storage, motion.cmd_movej)
        live = LiveCommands(cfg, self.robot, self.store, self.view, self.link, self.runs)
        runs = RunCommands(self.store, self.runs, self.status)
        telemetry = TelemetryCommands(self.store)
        metrics = MetricsCommands(self.collector)
        self.ros2: Any = None   # the ROS 2 bridge (started in start() when configured)
        #: the socket's commands (docs/SOCKET.md; ``subscribe`` is the server's own)
        self.commands: dict[str, Command] = {
            "status": self.status.cmd_status,
            "upload": jobs.cmd_upload,
            "list": jobs.cmd_list,
            "start": jobs.cmd_start,
            "stop": motion.cmd_stop,
            "estop": motion.cmd_estop,
            "hold": motion.cmd_hold,
            "resume": motion.cmd_resume,
            "reset": motion.cmd_reset,
            "movej": motion.cmd_movej,
            "runs": runs.cmd_runs,
            "telemetry": telemetry.cmd_telemetry,
            "reset_stats": motion.cmd_reset_stats,
            "speed": motion.cmd_speed,
            "metrics": metrics.cmd_metrics,
            "delete_job": jobs.cmd_delete_job,
            "live_start": live.cmd_live_start,
            "live_cmd": live.cmd_live_cmd,
        }

    def start(self) -> None:
        """Start the live view (when configured), the checker and the real-time process; wait
        until the loop runs (RuntimeError when it does not). The ROS 2 bridge (``ros2``) is built
        before the loop (its imports and DDS domain take seconds on a loaded host: not while the
        arm is held) and started after it."""
        self.runs.start_live_view()
        self.checker.start()
        if self.cfg.ros2:  # the ros2 extra, imported only when set
            from rakcd.daemon.service.ros2 import bridge

            self.ros2 = bridge.create(self.cfg, self.robot, self.n_servo, self.link.snapshot,
                                      self.commands)
        self.link.start()
        if self.ros2 is not None:
            self.ros2.start()

    def watch(self) -> None:
        """Main thread, every half second: notice a loop that died."""
        self.link.watch()

    def closing(self) -> None:
        """A stop was asked for (signal): the loop's exit that follows is not a death."""
        self.link.closing()

    def shutdown(self, timeout: float | None = None) -> int:
        """Stop the loop smoothly (it ends any motion and holds), drain, close. Returns the
        loop's exit code (-1 if it had to be killed)."""
        if self.ros2 is not None:
            self.ros2.stop()
        # the loop: the stop ramp and its grace (SHUTDOWN_GRACE_S), then the goodbye (CLOSE_TIMEOUT_S)
        code = self.link.stop(timeout if timeout is not None else self.cfg.stop_time_s + 4.5)
        self.runs.end_all("stopped", "daemon stopped", self.link.shm)
        self.checker.close()
        self.link.close()
        self.runs.stop_live_view()
        return code if code is not None else -1
