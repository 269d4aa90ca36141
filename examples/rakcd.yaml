# Example rakcd configuration (every setting, unit and default: docs/CONFIG.md).
# Run: rakcd --config examples/rakcd.yaml --port /path/to/servo/tty
port: /dev/ttyUSB0            # device path, pty, or pyserial URL (socket://host:port)
baud: 460800                  # bit/s; too slow for the set-point stream is refused
robot: puma562                # model of the arm behind the servo (6 servo joints)
period_s: 0.002               # s
feedback_mode: commanded      # commanded | measured
following_error_deg: 2.0      # deg; beyond it the daemon faults naming the joint
feedback_timeout_s: 0.1       # s without FEEDBACK -> FAULT
stop_time_s: 0.5              # s; stop / hold ramp the trajectory rate to 0 over this
sched_fifo: true              # loop thread SCHED_FIFO when permitted
fifo_priority: 50
mlockall: true
telemetry_chunk_rows: 250     # rows per telemetry write (a SIGKILL loses at most one chunk)
log_level: info
