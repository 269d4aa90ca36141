"""A streamed joint-position target, followed by a jerk-limited online trajectory (ruckig).

Pure: no clock, no I/O. Each cycle :meth:`JointStream.follow` moves the state (position rad,
velocity rad/s, acceleration rad/s^2 per joint) one period along ruckig's time-optimal,
time-synchronized trajectory from the state itself to the newest target, arriving at rest: a
target that changes mid-motion is taken from the current position, velocity and acceleration,
so both stay continuous and the jerk stays within its limit. :meth:`JointStream.brake` moves it
one period along the jerk-limited stop from the current state (ruckig's velocity interface,
target velocity 0), the joints slowing together. Either way, every cycle's velocity,
acceleration and jerk are within the limits it was made with (live mode's:
:class:`rakcd.core.motion.live.LiveLimits`).

Each plan ends at rest on its target, within the joints' bounds (the targets are); a plan made
at speed may pass a new target that lies inside its braking distance and come back to it (the
joints' motions are time-synchronized, so a joint may also go past its own target while the
slowest one arrives), but never leaves the bounds: the loop's acceleration bound keeps each
joint on its braking curve toward its limits as well. The ruckig objects are made once; a cycle
allocates only the small lists that carry the state across pybind.
"""

from __future__ import annotations

from collections.abc import Sequence

import ruckig


class JointStream:
    """The follower of one live session's joint-position targets (n joints, SI)."""

    def __init__(self, max_velocity: Sequence[float], max_acceleration: Sequence[float],
                 max_jerk: Sequence[float], period: float) -> None:
        """Per joint: ``max_velocity`` rad/s, ``max_acceleration`` rad/s^2, ``max_jerk``
        rad/s^3 (finite, positive); ``period`` s, the cycle."""
        self.n = n = len(max_velocity)
        self._otg = ruckig.Ruckig(n, period)
        self._inp = inp = ruckig.InputParameter(n)
        self._out = ruckig.OutputParameter(n)
        inp.max_velocity = [float(x) for x in max_velocity]
        inp.max_acceleration = [float(x) for x in max_acceleration]
        inp.max_jerk = [float(x) for x in max_jerk]
        inp.synchronization = ruckig.Synchronization.Time
        self._zeros = [0.0] * n
        inp.target_velocity = self._zeros
        inp.target_acceleration = self._zeros
        self._target: list[float] = list(self._zeros)
        self.position: list[float] = list(self._zeros)
        self.velocity: list[float] = list(self._zeros)
        self.acceleration: list[float] = list(self._zeros)

    def reset(self, q: list[float]) -> None:
        """Start at rest at ``q`` (rad), with ``q`` as the target."""
        self.position = [float(x) for x in q[:self.n]]
        self.velocity = list(self._zeros)
        self.acceleration = list(self._zeros)
        self._target = list(self.position)
        inp = self._inp
        inp.current_position = self.position
        inp.current_velocity = self._zeros
        inp.current_acceleration = self._zeros
        inp.target_position = self._target
        self._otg.reset()

    @property
    def at_rest(self) -> bool:
        """No joint moving nor accelerating (exactly)."""
        return not any(self.velocity) and not any(self.acceleration)

    def target(self) -> list[float]:
        """The target followed (rad)."""
        return list(self._target)

    def follow(self, target: list[float]) -> bool:
        """One period toward ``target`` (rad, within the joints' bounds); True once on it at rest."""
        inp = self._inp
        if target != self._target:
            self._target = list(target)
            inp.target_position = self._target
        inp.control_interface = ruckig.ControlInterface.Position
        return self._update(self._target)

    def brake(self) -> bool:
        """One period of the jerk-limited stop from the current state; True once at rest."""
        if self.at_rest:
            return True
        self._inp.control_interface = ruckig.ControlInterface.Velocity
        return self._update(None)

    def _update(self, arrive: list[float] | None) -> bool:
        """One ruckig step; at the plan's end the state is set exactly to its end (``arrive``:
        the position, else where it stopped) at rest. A plan ruckig cannot make (it reports an
        error) is replaced by the stop; a stop it cannot make raises (the loop faults, and its
        supervisor brakes)."""
        inp, out = self._inp, self._out
        res = self._otg.update(inp, out)
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            inp.control_interface = ruckig.ControlInterface.Velocity
            res = self._otg.update(inp, out)
            arrive = None
            if res not in (ruckig.Result.Working, ruckig.Result.Finished):
                raise RuntimeError(f"ruckig found no stop from the joints' state: {res.name}")
        if res == ruckig.Result.Finished:
            self.position = list(arrive) if arrive is not None else out.new_position
            self.velocity = list(self._zeros)
            self.acceleration = list(self._zeros)
            inp.current_position = self.position
            inp.current_velocity = self._zeros
            inp.current_acceleration = self._zeros
            return True
        out.pass_to_input(inp)
        self.position = out.new_position
        self.velocity = out.new_velocity
        self.acceleration = out.new_acceleration
        return False
