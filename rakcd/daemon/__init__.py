"""rakcd daemon: the real-time loop, serial link, state machine, control socket, telemetry.

The console script ``rakcd`` is :func:`rakcd.daemon.main.main`.
"""
