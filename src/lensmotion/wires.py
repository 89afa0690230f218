"""The emulator's two digital wires on a local socket, standing in for a real rig's trigger cables.

A real rig has two cables between controller and camera: the controller's trigger output to the camera's trigger
input (the paper's direction: the first command starts the exposure), and the camera's hot-shoe X-sync or
exposure-active output to the controller's trigger input (the camera starts a stored program). The emulator
(``lensmotion emulate --wire-socket PATH``) has neither cable, so it offers both on a Unix datagram socket:

- a client sends ``input low`` or ``input high``: the controller's trigger input takes that level before the
  next tick (the camera's output changed);
- a client sends ``subscribe``: from then on the emulator sends it ``output high TICK`` / ``output low TICK``
  whenever the controller's trigger output changes (TICK: the controller tick it changed on).

:class:`WireClient` is that client; ``lensmotion shoot --wire emulator:PATH`` uses it to relay the emulated
controller's trigger output to a camera's software trigger, and a camera's exposure start to the emulated input.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time

__all__ = ["WireError", "WireServer", "WireClient"]


class WireError(RuntimeError):
    """The wire socket could not be opened or answered."""


class WireServer:
    """The emulator's end: a bound datagram socket, polled once a tick without blocking.

    Parameters
    ----------
    path : str or os.PathLike
        Socket path to bind (replaced if a stale socket is there).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        if os.path.exists(self.path):
            os.unlink(self.path)
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._socket.bind(self.path)
        except OSError as error:
            self._socket.close()
            raise WireError(f"cannot bind the wire socket {self.path}: {error}") from error
        self._socket.setblocking(False)
        self._subscribers = set()

    def poll(self):
        """Handle waiting datagrams; return the last input level asked for (True high), or None."""
        level = None
        while True:
            try:
                data, sender = self._socket.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return level
            words = data.decode("ascii", "replace").split()
            if words == ["subscribe"] and sender:
                self._subscribers.add(sender)
            elif len(words) == 2 and words[0] == "input" and words[1] in ("low", "high"):
                level = words[1] == "high"

    def output_changed(self, level, tick):
        """Tell every subscriber that the trigger output is now ``level`` (since controller ``tick``)."""
        message = f"output {'high' if level else 'low'} {int(tick)}".encode("ascii")
        for subscriber in list(self._subscribers):
            try:
                self._socket.sendto(message, subscriber)
            except OSError:
                self._subscribers.discard(subscriber)

    def close(self):
        """Close and remove the socket."""
        self._socket.close()
        if os.path.exists(self.path):
            os.unlink(self.path)


class WireClient:
    """A host-side end of :class:`WireServer`: drive the controller's input, hear its output.

    Parameters
    ----------
    path : str or os.PathLike
        The emulator's ``--wire-socket``.
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        if not os.path.exists(self.path):
            raise WireError(f"no wire socket at {self.path}: start `lensmotion emulate --wire-socket {self.path}`")
        self._folder = tempfile.TemporaryDirectory(prefix="lensmotion-wire-")
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._socket.bind(os.path.join(self._folder.name, "client"))
        self._socket.settimeout(0.0)
        self._send("subscribe")

    def _send(self, text):
        try:
            self._socket.sendto(text.encode("ascii"), self.path)
        except OSError as error:
            raise WireError(f"the wire socket {self.path} does not answer: {error}") from error

    def set_input(self, level):
        """Set the controller's trigger input: True high, False low."""
        self._send(f"input {'high' if level else 'low'}")

    def pulse_input(self, active_high=False, width_s=0.01):
        """Drive the input to its active level for ``width_s`` and back (a hot shoe's contact closing)."""
        self.set_input(active_high)
        time.sleep(width_s)
        self.set_input(not active_high)

    def wait_output(self, level, timeout_s):
        """Wait until the controller's trigger output changes to ``level``.

        Parameters
        ----------
        level : bool
        timeout_s : float

        Returns
        -------
        int or None
            The controller tick of the change, None on timeout.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._socket.settimeout(left)
            try:
                data = self._socket.recv(64)
            except (socket.timeout, BlockingIOError):
                return None
            words = data.decode("ascii", "replace").split()
            if len(words) == 3 and words[0] == "output" and (words[1] == "high") == bool(level):
                return int(words[2])

    def close(self):
        """Close the client socket."""
        self._socket.close()
        self._folder.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
