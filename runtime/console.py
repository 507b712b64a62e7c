"""What the user sees: one place for messages, node logs and the live status line (rich).

``quiet`` silences progress and info; warnings from nodes and errors are always shown (stderr).
"""
from __future__ import annotations

import sys
import time

from rich.console import Console as RichConsole
from rich.live import Live
from rich.text import Text

_LEVEL_STYLE = {"debug": "dim", "info": "", "warning": "yellow", "error": "bold red"}


class Console:
    def __init__(self, quiet: bool = False, verbose: bool = False):
        self.quiet, self.verbose = quiet, verbose
        self.out = RichConsole(stderr=True, highlight=False)
        self._live: Live | None = None
        self._last_status = 0.0

    def info(self, message: str) -> None:
        if not self.quiet:
            self.out.print(message, markup=False)

    def warn(self, message: str) -> None:
        self.out.print(Text(message, style="yellow"))

    def error(self, message: str) -> None:
        self.out.print(Text(f"error: {message}", style="bold red"))

    def node_log(self, node: str, level: str, message: str) -> None:
        if level in ("warning", "error") or (self.verbose and not self.quiet) or (level == "info" and not self.quiet):
            if level == "debug" and not self.verbose:
                return
            self.out.print(Text(f"[{node}] {message}", style=_LEVEL_STYLE.get(level, "")))

    def child_output(self, node: str, line: str) -> None:
        if line.strip():
            self.out.print(Text(f"[{node}] {line}", style="dim"))

    def status(self, sim_time_ns: int, recorded: int, states: dict[str, str]) -> None:
        if self.quiet or not self.out.is_terminal:
            return
        now = time.monotonic()
        if now - self._last_status < 0.25:
            return
        self._last_status = now
        marks = " ".join(f"{n}:{'✓' if s in ('running', 'ready') else s}" for n, s in states.items())
        text = Text(f"sim {sim_time_ns / 1e9:8.2f} s │ recorded {recorded:>8} │ {marks}")
        if self._live is None:
            self._live = Live(text, console=self.out, refresh_per_second=4, transient=True)
            self._live.start()
        else:
            self._live.update(text)

    def stop_status(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


def fail(message: str, code: int = 2) -> None:
    """Print an error without a traceback and exit."""
    RichConsole(stderr=True, highlight=False).print(Text(f"error: {message}", style="bold red"))
    sys.exit(code)
