"""A null-modem cable between two pseudo-terminals (what ``socat pty pty`` does), for RTU tests.

``python -m hw_adapter.ptybridge`` prints ``READY <device-a> <device-b>`` and then copies bytes
between the two until killed: serve the emulator on one device and connect the loop to the other.
"""
from __future__ import annotations

import os
import select
import sys
import termios
import tty


def _raw_pty() -> tuple[int, str]:
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)  # no echo or line editing: Modbus RTU frames are binary
    return master, os.ttyname(slave)


def main() -> int:
    (ma, pa), (mb, pb) = _raw_pty(), _raw_pty()
    print(f"READY {pa} {pb}", flush=True)
    peer = {ma: mb, mb: ma}
    while True:
        ready, _, _ = select.select([ma, mb], [], [])
        for fd in ready:
            try:
                data = os.read(fd, 4096)
            except OSError:  # no process has the other end open yet
                continue
            if data:
                os.write(peer[fd], data)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(0)
