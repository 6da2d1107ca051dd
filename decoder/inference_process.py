"""The online model in its own process, so that no Python thread of the app can delay it.

A forward pass of the accelerated ATCNet is ~40 small torch operations; each gives up and takes
back Python's GIL. In the app's process the GUI thread (pyqtgraph drawing, in Python) holds the
GIL for up to a switch interval at a time, so in a thread a 1.3 ms inference took 3-300 ms
(measured: see benchmarks/online_latency.py). Here the model runs in a child process with its
own interpreter; the decoder worker thread only sends the window (one ``send_bytes`` of 112 kB)
and reads back four probabilities.

Protocol over a :func:`multiprocessing.Pipe` (spawn context, so nothing of the app's state,
threads or Qt is inherited): the child loads the model with every check of
:func:`decoder.model_files.load_model` and answers ``b"R"`` (ready) or ``b"E" + message``;
then for each window (float32 ``(samples, channels)`` bytes) it answers ``b"P"`` + float32
probabilities or ``b"E"`` + message. An empty message or a closed pipe ends it (so it ends when
the app dies). :meth:`InferenceProcess.probabilities` raises :class:`InferenceError` for an
error, a dead child or no answer within ``timeout`` (the worker then stands the robot).
"""
from __future__ import annotations

import multiprocessing as mp
import threading

import numpy as np

#: seconds the first start may take (importing torch, loading, warming up)
START_TIMEOUT = 60.0


class InferenceError(RuntimeError):
    pass


def _serve(conn, path: str, sha256: str | None, channel_names, n_times: int) -> None:  # pragma: no cover - child
    try:
        import torch

        torch.set_num_threads(1)
        from decoder.model_files import load_model
        from decoder.training import forward_module

        model, _info = load_model(path, expected_sha256=sha256, channel_names=channel_names)
        forward = forward_module(model)
        if hasattr(forward, "invalidate"):
            forward.invalidate()
        with torch.inference_mode():
            forward(torch.zeros(1, len(channel_names), n_times))
    except Exception as e:
        conn.send_bytes(b"E" + f"{type(e).__name__}: {e}".encode())
        return
    conn.send_bytes(b"R")
    n_ch = len(channel_names)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not data:
            return
        try:
            x = torch.from_numpy(np.frombuffer(data, np.float32).reshape(-1, n_ch).T.copy())[None]
            with torch.inference_mode():
                p = torch.softmax(forward(x).float(), dim=1)[0].numpy().astype(np.float32)
            conn.send_bytes(b"P" + p.tobytes())
        except Exception as e:
            conn.send_bytes(b"E" + f"{type(e).__name__}: {e}".encode())


class InferenceProcess:
    """A model file served by a child process (see the module docstring). Thread-safe."""

    def __init__(self, path, *, expected_sha256: str | None, channel_names, n_times: int = 1750,
                 timeout: float = 0.5):
        self.path = str(path)
        self.timeout = timeout
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self.path, expected_sha256, list(channel_names), n_times),
                                 name="mi-teleop-decoder", daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()
        self._ready = False
        self.error: str | None = None

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    def wait_ready(self, timeout: float = START_TIMEOUT) -> None:
        """Block until the model is loaded; raises InferenceError with the child's message."""
        with self._lock:
            self._wait_ready_locked(timeout)

    def _wait_ready_locked(self, timeout: float) -> None:
        if self._ready:
            return
        if self.error:
            raise InferenceError(self.error)
        try:
            if not self._conn.poll(timeout):
                raise InferenceError(f"the decoder process did not load {self.path} within {timeout:g} s")
            msg = self._conn.recv_bytes()
        except (EOFError, OSError):
            msg = b"Ethe decoder process ended while loading the model"
        if msg[:1] == b"R":
            self._ready = True
            return
        self.error = f"the decoder process could not load {self.path}: {msg[1:].decode(errors='replace')}"
        raise InferenceError(self.error)

    def probabilities(self, window: np.ndarray) -> np.ndarray:
        with self._lock:
            self._wait_ready_locked(self.timeout)
            try:
                self._conn.send_bytes(np.ascontiguousarray(window, dtype=np.float32).tobytes())
                if not self._conn.poll(self.timeout):
                    raise InferenceError(f"the decoder process gave no answer within {self.timeout:g} s")
                msg = self._conn.recv_bytes()
            except (EOFError, OSError, BrokenPipeError) as e:
                code = self._proc.exitcode
                raise InferenceError(f"the decoder process is gone (exit code {code}): {e}") from None
            if msg[:1] == b"P":
                return np.frombuffer(msg[1:], np.float32).copy()
            raise InferenceError(f"the decoder process failed: {msg[1:].decode(errors='replace')}")

    def close(self) -> None:
        try:
            self._conn.send_bytes(b"")
        except (OSError, ValueError):
            pass
        self._proc.join(1.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        self._conn.close()
