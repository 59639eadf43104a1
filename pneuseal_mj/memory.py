"""How much memory a run may use: the kernel's estimate of what it can allocate without swapping."""

from pathlib import Path


def _read(path):
    try:
        return Path(path).read_text()
    except OSError:
        return None


def available_bytes():
    """``MemAvailable`` of /proc/meminfo, lowered to the cgroup v2 limit's free room when that
    is tighter (containers); None where neither can be read (then no check is made)."""
    meminfo = _read("/proc/meminfo")
    free = None
    for line in (meminfo or "").splitlines():
        if line.startswith("MemAvailable:"):
            free = int(line.split()[1]) * 1024
    limit, current = _read("/sys/fs/cgroup/memory.max"), _read("/sys/fs/cgroup/memory.current")
    if limit and current and limit.strip().isdigit() and current.strip().isdigit():
        room = max(int(limit) - int(current), 0)
        free = room if free is None else min(free, room)
    return free


def format_bytes(n):
    """``n`` bytes as e.g. '7.28 TiB'."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1024
