"""Running a command with its stderr on a pseudo-terminal, where progress bars are drawn."""
from __future__ import annotations

import os
import subprocess


def stderr_on_a_terminal(args: list[str]) -> tuple[int, str]:
    """Run ``args`` with stderr on a pseudo-terminal; (exit code, what the terminal got)."""
    master, slave = os.openpty()
    try:
        proc = subprocess.run(args, stderr=slave, stdout=subprocess.DEVNULL, timeout=300)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace")
