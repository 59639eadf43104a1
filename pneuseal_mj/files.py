"""Output files: checks made before a long run, so a bad path fails in a second, not at the end."""

from pathlib import Path

from .errors import ParameterError


def check_writable(path):
    """Raise ParameterError now, before a long run, if ``path`` cannot be written.

    Tries to open the file for appending (and removes it again if it did not exist), which is
    the only check that holds for every cause: permissions, read-only file systems, root.
    """
    path = Path(path)
    if path.is_dir():
        raise ParameterError(f"output path {path} is a directory")
    parent = path.parent
    if not parent.is_dir():
        raise ParameterError(f"output directory {parent} does not exist")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise ParameterError(f"output path {path} is not writable ({exc.strerror})") from None
    if not existed:
        path.unlink()
