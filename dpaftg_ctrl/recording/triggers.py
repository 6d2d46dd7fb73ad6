"""Start/stop signals of a hand-guided recording: key presses on the terminal (or lines on a pipe).

``KeyTrigger`` reads its input on a thread of its own: in a terminal single keys (cbreak mode: Enter or space
toggles, ``q`` quits), otherwise whole lines (an empty line or ``s`` toggles, ``q`` quits), so that a script
or a test can drive it through a pipe. The gripper's button is a device of its own
(``dpaftg_ctrl.drivers.can_gripper.button``), polled by the command.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
from typing import IO, Any

__all__ = ["KeyTrigger"]


class KeyTrigger:
    def __init__(self, stream: IO[str] | None = None) -> None:
        self.stream = stream if stream is not None else sys.stdin
        self.events: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._saved: Any = None
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if self.tty:
            with contextlib.suppress(Exception):  # not a real terminal after all: line mode
                import termios
                import tty

                fd = self.stream.fileno()
                self._saved = termios.tcgetattr(fd)
                tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._run, name="dpaftg-keys", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            try:
                got = self.stream.read(1) if self._saved is not None else self.stream.readline()
            except (OSError, ValueError):
                return
            if not got:  # end of input: nothing more will come
                self.events.put("eof")
                return
            key = got.strip().lower()
            if key in ("", "s"):
                self.events.put("toggle")
            elif key == "q":
                self.events.put("quit")

    def take(self) -> list[str]:
        """The events since the last call: "toggle", "quit", "eof"."""
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Give the terminal its settings back (the reading thread is a daemon)."""
        if self._saved is not None:
            with contextlib.suppress(Exception):
                import termios

                termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None
