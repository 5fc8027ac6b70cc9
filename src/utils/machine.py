"""One line that says which machine a measurement came from."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def describe_machine() -> str:
    """``"<CPU model>, <n> cores"`` (the model from ``/proc/cpuinfo`` on Linux, else ``platform``)."""
    model = ""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text(errors="replace").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    return f"{model}, {os.cpu_count()} cores"
