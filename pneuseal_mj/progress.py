"""Progress of long work (a simulation, a sweep) on a terminal, through tqdm; quiet on a pipe.

A bar is drawn only when its stream is a terminal: a run whose stderr goes to a file or a pipe
writes no progress at all (its results and summaries say what happened). tqdm is imported on
the first bar drawn, so a run that draws none (``--quiet``, a pipe) never loads it.
"""

import os


class _Off:
    """The bar that draws nothing (not a terminal, or not asked for)."""

    def update(self, n=1):
        pass

    def set_postfix_str(self, text):
        pass

    def close(self):
        pass


def bar(total, stream, *, initial=0, unit="it", desc=None, enabled=True):
    """A tqdm bar of ``total`` steps on ``stream``, or one that draws nothing (see module)."""
    if not (enabled and getattr(stream, "isatty", lambda: False)()):
        return _Off()
    from tqdm import tqdm  # the one import of tqdm: only when a bar is drawn

    # tqdm sizes the bar from the terminal, and draws nothing on one that reports no size (a
    # fresh pseudo-terminal says 0 x 0: an empty line, and every bar below its last row): then
    # a fixed 80 x 24
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        size = os.terminal_size((0, 0))
    known = size.columns > 0 and size.lines > 0
    return tqdm(
        total=total,
        initial=initial,
        unit=unit,
        desc=desc,
        file=stream,
        ncols=None if known else 80,
        nrows=None if known else 24,
        dynamic_ncols=known,
    )


class SampleBar:
    """``progress(k, n)`` for ``simulate`` (called with the sample count): a bar of samples."""

    def __init__(self, stream, enabled=True):
        self._stream, self._enabled, self._bar, self._done = stream, enabled, None, 0
        self._opening = False

    def __call__(self, k, n):
        if self._bar is None:
            self._opening = True
            self._bar = bar(
                n, self._stream, unit="sample", desc="simulating", enabled=self._enabled
            )
        self._bar.update(k - self._done)
        self._done = k
        if k >= n:
            self.close()

    def close(self):
        """End the bar's line (where it stopped, for a run that stopped early); idempotent."""
        if self._bar is not None:
            self._bar.close()
        elif self._opening and self._enabled and self._stream.isatty():
            # Ctrl-C while tqdm was drawing the bar's first line: the bar never reached us to
            # be closed, so end the line it may have drawn (at worst one blank line)
            self._stream.write("\n")
            self._stream.flush()
        self._opening = False
