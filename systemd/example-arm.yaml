# /etc/rakcd/NAME.yaml - configuration of rakcd@NAME.service (all settings: docs/CONFIG.md).
# The socket and state directory are set by the unit (/run/rakcd/NAME, /var/lib/rakcd/NAME).
port: /dev/rakcd-arm1          # stable name from 99-rakcd-usb-serial.rules
baud: 460800                   # bit/s; rakcd refuses a rate too slow for the stream
robot: puma562
period_s: 0.002                # s
feedback_mode: commanded
stop_time_s: 0.5               # s; TimeoutStopSec=20s in the unit covers it
