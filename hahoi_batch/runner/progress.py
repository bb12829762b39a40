"""Progress line for long jobs: a live line on a terminal, plain periodic lines in a log.

The line names the stage each running sequence is in: ``running 5 (human 2, contact 1, physics 2)``.
"""

from __future__ import annotations

import sys
import time


def _fmt_eta(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "--"
    seconds = int(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Progress:
    """Counts sequences and frames; prints at most every ``interval`` seconds (0.5 s on a TTY)."""

    def __init__(self, total: int, stream=None, interval: float = 5.0, skipped: int = 0):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = 0.5 if self.tty else interval
        self.total = total
        self.skipped = skipped
        self.done = self.failed = self.running = self.frames = 0
        self.stages: dict[str, int] = {}
        self.t0 = time.monotonic()
        self._last = 0.0

    def due(self) -> bool:
        """Whether the next ``update`` would print (callers skip costly ``stages`` counts otherwise)."""
        return time.monotonic() - self._last >= self.interval

    def update(self, *, done=0, failed=0, frames=0, running=None, stages=None, force=False) -> None:
        """Count finished sequences and frames; ``running``: sequences in flight; ``stages``:
        {stage name: sequences in it} of those."""
        self.done += done
        self.failed += failed
        self.frames += frames
        if running is not None:
            self.running = running
        if stages is not None:
            self.stages = {k: v for k, v in stages.items() if v}
        now = time.monotonic()
        if force or now - self._last >= self.interval:
            self._last = now
            self._print(self.line())

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.t0, 1e-9)
        finished = self.done + self.failed
        rate = finished / elapsed
        remaining = self.total - self.skipped - finished
        eta = remaining / rate if rate > 0 else float("inf")
        in_stages = f" ({', '.join(f'{k} {v}' for k, v in self.stages.items())})" if self.stages and self.running else ""
        return (
            f"[{finished + self.skipped}/{self.total}] done {self.done + self.skipped} failed {self.failed} "
            f"running {self.running}{in_stages} | {self.frames / elapsed:.1f} frames/s | elapsed {_fmt_eta(elapsed)} ETA {_fmt_eta(eta)}"
        )

    def _print(self, text: str) -> None:
        if self.tty:
            self.stream.write("\r\x1b[2K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        self.update(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
