"""The measuring pieces both benches use (``bench`` for PPO, ``bench --agent rainbow``): the machine's description,
a device sync before a clock is read, a call rate, and the process's resident memory (now, at its peak since a reset
of the kernel's counter, and over the whole process). One place, so the two benches read time and memory alike."""

from __future__ import annotations

import os
import platform
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch


def machine_info(device: torch.device) -> dict[str, Any]:
    """The CPU's model name (from ``/proc/cpuinfo`` where there is one), its cores, torch's version, the device and,
    on CUDA, the GPU's name: what a bench's figures were measured on."""
    cpu = platform.processor() or "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "device": str(device)}
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a clock read after it counts that work (CUDA runs async)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def rate(fn: Callable[[], Any], count: int, repeats: int, device: torch.device) -> float:
    """``count * repeats / seconds`` of ``repeats`` calls of ``fn``, after one untimed warm-up call (first-touch
    allocations, lazy initialisation) and with the device synced at both ends."""
    fn()
    sync(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync(device)
    return count * repeats / (time.perf_counter() - start)


def reset_peak_rss() -> bool:
    """Restart the kernel's peak-RSS counter (VmHWM) of this process, so that a phase's own peak can be read
    (Linux >= 4.0); False where that is not possible."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def max_rss_mib() -> float:
    """The whole process's peak resident memory (``ru_maxrss`` is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _status_mib(field: str) -> float | None:
    """A memory line of ``/proc/self/status`` (``VmHWM``, ``VmRSS``) in MiB; None off Linux."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def peak_rss_mib() -> float:
    """Peak resident memory since the last :func:`reset_peak_rss` (VmHWM), or the process's (ru_maxrss) off Linux."""
    peak = _status_mib("VmHWM")
    return max_rss_mib() if peak is None else peak


def rss_mib() -> float | None:
    """Resident memory now (VmRSS), None off Linux."""
    return _status_mib("VmRSS")
