"""LiDAR odometry in a child process of its own, beside a node's Python threads.

KISS-ICP's C++ registration (:class:`~sparse_enhance.core.odometry.LidarOdometry`) keeps the
interpreter lock for the whole of its ~40 ms a sweep: py-spy (``--gil``) on enhance_node
without a velocity topic had the odometry thread holding it 46 % of the wall time, so the
frames' Python work waited for it whatever thread it ran on. A child process has an
interpreter (and lock) of its own; :class:`OdometryProcess` is a drop-in for
:class:`LidarOdometry` (``register``, ``reset``, ``counters``, ``last_status``,
``track_length``) that forwards each sweep to one.

The child is ``python -m sparse_enhance.core.odometry_process``: it imports numpy, SciPy and
KISS-ICP only, reads framed pickles (an 8-byte little-endian length, then the pickle) on its
stdin and answers each on its stdout; it exits at the end of its stdin, so it ends with its
parent however the parent ends. Registering in the child gives exactly what registering in
this process gives (the same code on the same float32 points).
"""

import os
from pathlib import Path
import pickle
import select
import struct
import subprocess
import sys
import threading
import time
from typing import Any, BinaryIO

import numpy as np

from sparse_enhance.core.odometry import LidarOdometry, OdometryConfig, OdometryStep
from sparse_enhance.errors import EgoMotionError

_HEADER = struct.Struct('<Q')
START_TIMEOUT_S = 60.0
"""Longest wait for the child to import its modules and build the odometry, s."""


class OdometryProcessError(EgoMotionError):
    """The odometry's child process died, hung or could not start."""


def _send(stream: BinaryIO, message: Any) -> None:
    data = pickle.dumps(message, protocol=5)
    stream.write(_HEADER.pack(len(data)))
    stream.write(data)
    stream.flush()


def _read_exactly(fd: int, size: int, deadline: 'float | None') -> bytes:
    """Read ``size`` bytes from a file descriptor, or raise OdometryProcessError."""
    chunks, left = [], size
    while left:
        if deadline is not None:
            wait = deadline - time.monotonic()
            if wait <= 0 or not select.select([fd], [], [], wait)[0]:
                raise OdometryProcessError('the odometry process did not answer in time')
        chunk = os.read(fd, min(left, 1 << 20))
        if not chunk:
            raise OdometryProcessError('the odometry process ended')
        chunks.append(chunk)
        left -= len(chunk)
    return b''.join(chunks)


def _receive(fd: int, deadline: 'float | None' = None) -> Any:
    (size,) = _HEADER.unpack(_read_exactly(fd, _HEADER.size, deadline))
    return pickle.loads(_read_exactly(fd, size, deadline))


class OdometryProcess:
    """:class:`LidarOdometry` run in a child process; same interface, same results.

    One call at a time (a lock serialises them); the waiting caller holds no interpreter
    lock while the child registers.

    Args:
        config: The :class:`OdometryConfig`.
        T_lidar_imu: (4, 4) float64 LiDAR <- IMU extrinsics.
        timeout_s: Longest wait for one registration's answer, s (the child is then stopped
            and :class:`OdometryProcessError` raised; so is every later call).

    Raises:
        OdometryProcessError: The child could not start.
    """

    def __init__(self, config: 'OdometryConfig | None' = None, *,
                 T_lidar_imu: 'np.ndarray | None' = None, timeout_s: float = 10.0) -> None:
        self.config = config or OdometryConfig()
        self.timeout_s = float(timeout_s)
        self.counters = {'registered': 0, 'failed': 0, 'tracks': 0}
        self.last_status = ''
        #: Wall and CPU ms of the last registration in the child.
        self.last_elapsed_ms = (0.0, 0.0)
        self._track_length = 0
        self._lock = threading.Lock()
        self._error: 'str | None' = None
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env['PYTHONPATH'] = os.pathsep.join([root] + [p for p in [env.get('PYTHONPATH')] if p])
        try:
            self._child = subprocess.Popen(
                [sys.executable, '-m', 'sparse_enhance.core.odometry_process'],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        except OSError as exc:
            raise OdometryProcessError(f'the odometry process could not start: {exc}') from exc
        self._call(('init', self.config, None if T_lidar_imu is None
                    else np.asarray(T_lidar_imu, np.float64)), START_TIMEOUT_S)

    @property
    def pid(self) -> int:
        """The child's process id."""
        return self._child.pid

    @property
    def track_length(self) -> int:
        """Registered sweeps of the current track (as of the last answer)."""
        return self._track_length

    def _call(self, message: tuple, timeout_s: float) -> Any:
        with self._lock:
            if self._error is not None:
                raise OdometryProcessError(self._error)
            try:
                _send(self._child.stdin, message)
                kind, value, state = _receive(self._child.stdout.fileno(),
                                              time.monotonic() + timeout_s)
            except (OSError, OdometryProcessError, pickle.UnpicklingError, EOFError) as exc:
                code = self._stop()
                self._error = f'LiDAR odometry process failed ({exc}; exit code {code})'
                raise OdometryProcessError(self._error) from exc
            self.counters, self.last_status, self._track_length, self.last_elapsed_ms = state
            if kind == 'error':
                raise OdometryProcessError(f'LiDAR odometry process: {value}')
            return value

    def register(self, stamp_ns: int, points_lidar: np.ndarray,
                 moving_rows: 'np.ndarray | None' = None) -> OdometryStep:
        """Register one sweep in the child; see :meth:`LidarOdometry.register`.

        Raises:
            OdometryProcessError: The child died, hung past ``timeout_s`` or failed.
        """
        xyz = np.ascontiguousarray(np.asarray(points_lidar)[:, :3], np.float32)
        rows = None if moving_rows is None else np.asarray(moving_rows, np.int32)
        return self._call(('register', int(stamp_ns), xyz, rows), self.timeout_s)

    def reset(self) -> None:
        """Forget the map and the track (the next sweep starts a new one)."""
        self._call(('reset',), self.timeout_s)

    def _stop(self) -> 'int | None':
        child = self._child
        for stream in (child.stdin, child.stdout):
            try:
                stream.close()
            except OSError:
                pass
        try:
            return child.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            child.kill()
            return child.wait()

    def close(self) -> None:
        """End the child (idempotent); later calls raise OdometryProcessError."""
        with self._lock:
            if self._error is None:
                self._error = 'the LiDAR odometry process was closed'
                self._stop()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: B902 - interpreter shutdown
            pass


def _serve(stdin: BinaryIO, stdout: BinaryIO) -> int:
    """Serve the parent: build the odometry, answer each call until the end of stdin."""
    odometry = None
    fd = stdin.fileno()
    while True:
        try:
            message = _receive(fd)
        except OdometryProcessError:
            return 0  # the parent closed the pipe (or ended)
        kind = message[0]
        try:
            if kind == 'init':
                odometry = LidarOdometry(message[1], T_lidar_imu=message[2])
                value = None
            elif kind == 'register':
                value = odometry.register(message[1], message[2], message[3])
            elif kind == 'reset':
                odometry.reset()
                value = None
            else:
                raise ValueError(f'unknown call {kind!r}')
            answer = 'ok'
        except Exception as exc:  # noqa: B902 - reported to the parent, which decides
            answer, value = 'error', repr(exc)
        state = ((dict(odometry.counters), odometry.last_status, odometry.track_length,
                  odometry.last_elapsed_ms)
                 if odometry is not None else ({'registered': 0, 'failed': 0, 'tracks': 0},
                                               '', 0, (0.0, 0.0)))
        _send(stdout, (answer, value, state))


def main() -> int:
    """Serve the parent on the stdin and stdout this process was started with."""
    import signal
    # Ctrl-C reaches the whole process group: the child ends with its stdin instead.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The answers get the original stdout; anything else printed goes to stderr.
    answers = os.fdopen(os.dup(sys.stdout.fileno()), 'wb')
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    return _serve(sys.stdin.buffer, answers)


if __name__ == '__main__':
    sys.exit(main())
