"""The online model in its own process, so that no Python thread of the app can delay it, and a
protocol with that process that can never hand back a stale answer nor block its caller.

Why a process: a forward pass of the accelerated ATCNet is ~40 small torch operations; each
gives up and takes back Python's GIL. In the app's process the GUI thread (pyqtgraph drawing, in
Python) holds the GIL for up to a switch interval at a time, so in a thread a 1.3 ms inference
took 3-300 ms (measured: see benchmarks/online_latency.py). Here the model runs in a child
process (spawn context: nothing of the app's state, threads or Qt is inherited) with its own
interpreter.

The protocol. The window (float32 ``(samples, channels)``, 112 kB) is not sent through the
pipe: the caller copies it into a shared array made for that child (``RawArray``, passed to
it at its start) and sends a 12-byte request ``(request id, samples)``; the child copies the
window out of the array and answers ``(request id, b"P")`` + float32 probabilities, or
``(request id, b"E")`` + a message. Request ids increase for the life of the
:class:`InferenceProcess`; the caller reads answers until the one naming *its* request
arrives (within ``timeout``) and discards every other: an answer that came too late belongs to
an earlier window and is never used (it is drained by the next request, or by the supervisor
between requests, and counted in ``discarded``). So an answer used is always computed from its
own window: the caller writes the array for request ``n + 1`` only once ``n`` was answered or
given up; in the second case the child may read ``n + 1``'s data for ``n``, but that answer
names ``n`` and is discarded, and the child reads the array for ``n + 1`` only after that
request arrived, i.e. after the array was written.

Every operation is bounded in time:

* a send is a 12-byte message, and at most :data:`MAX_UNANSWERED` requests are ever unread
  by the child (one more makes the process count as hung: it is killed and restarted
  instead of sent to), so a send never meets a full pipe (a 112 kB ``send_bytes`` to a
  stopped child did: it blocked for good). Shared memory rather than a sender thread with a
  deadline: no thread hand-off (another wait for the GIL) on the latency path, and the copy into
  the array (0.1 ms on a busy 2-core machine) is cheaper than the pipe write it replaces;
* an answer is awaited with ``poll(timeout)``; a message is written whole, so ``recv`` never
  waits once ``poll`` says data is there;
* the start (spawn, importing torch, loading and warming up: seconds) happens in a background
  supervisor thread; the constructor returns at once. Until the child is ready every window
  raises :class:`InferenceError` at once ("still loading"): no decision, the robot stands.
  :attr:`ready` says whether it is; :meth:`wait_ready` waits (tests, command-line tools);
* :meth:`close` kills the child at once (``Process.kill``: a stopped child ignores a polite
  end message and ``SIGTERM``, and holds nothing that needs a clean end) and returns; the
  supervisor reaps it in the background. A request waiting for an answer ends at once (the
  pipe breaks).

Faults, restarted in the background by the supervisor, with every window "no decision" (the
reason names it) until the new child is ready: the child ending (a crash, a kill), or hung (a
request unanswered for ``hung_s``, or :data:`MAX_UNANSWERED` requests in a row unanswered).
A child that cannot load the model (its message, e.g. a file changed since the app's own
checks) is not restarted: :attr:`error` holds the message and every window raises it. A child
that dies or hangs while starting is tried :data:`START_ATTEMPTS` times in a row.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import struct
import threading
import time
from collections import deque

import numpy as np

log = logging.getLogger(__name__)

#: seconds one start may take (spawning, importing torch, loading, warming up)
START_TIMEOUT = 60.0
#: consecutive failed starts (died or timed out while loading) before giving up
START_ATTEMPTS = 3
#: requests in a row the child may leave unanswered; one more and it is hung (restarted)
MAX_UNANSWERED = 4
#: a request unanswered for this long means the child is hung (restarted)
HUNG_S = 2.0

_REQUEST = struct.Struct("<qI")  # request id, samples in the shared array
_ANSWER = struct.Struct("<qc")  # request id, b"P" (probabilities follow) | b"E" (a message follows)
_MAX_MESSAGE = 1000  # bytes of an error message


class InferenceError(RuntimeError):
    """No probabilities for this window (the message says why): no decision, the robot stands."""


def _serve(
    conn, shared, path: str, sha256: str | None, channel_names, n_times: int, delays: dict | None
) -> None:  # pragma: no cover - runs in the child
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
        conn.send_bytes(b"E" + f"{type(e).__name__}: {e}".encode()[:_MAX_MESSAGE])
        return
    conn.send_bytes(b"R")
    n_ch = len(channel_names)
    array = np.frombuffer(shared, dtype=np.float32)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):
            return  # the app closed the pipe or died
        if len(data) != _REQUEST.size:
            return  # the end message
        req, n = _REQUEST.unpack(data)
        try:
            if delays and req in delays:  # test hook: this request's answer is late
                time.sleep(delays[req])
            x = torch.from_numpy(array[: n * n_ch].reshape(n, n_ch).T.copy())[None]
            with torch.inference_mode():
                p = torch.softmax(forward(x).float(), dim=1)[0].numpy().astype(np.float32)
            out = _ANSWER.pack(req, b"P") + p.tobytes()
        except Exception as e:
            out = _ANSWER.pack(req, b"E") + f"{type(e).__name__}: {e}".encode()[:_MAX_MESSAGE]
        try:
            conn.send_bytes(out)
        except OSError:
            return


class _Child:
    """One started child process, its pipe and its shared window array."""

    def __init__(self, proc, conn, view: np.ndarray, first_id: int):
        self.proc = proc
        self.conn = conn
        self.view = view  # (capacity, channels) float32 over the shared array
        self.last_answered = first_id - 1  # id of the last answer read (answers come in order)
        self.sent: deque[tuple[int, float]] = deque()  # (id, time.monotonic()) of unanswered requests
        self.retired: str | None = None  # why it is being replaced

    def answered(self, rid: int) -> None:
        self.last_answered = max(self.last_answered, rid)
        while self.sent and self.sent[0][0] <= rid:
            self.sent.popleft()

    def oldest_unanswered(self) -> float | None:
        try:
            return self.sent[0][1]
        except IndexError:
            return None


class InferenceProcess:
    """A model file served by a child process (see the module docstring). Thread-safe; the
    constructor, :attr:`ready` and :meth:`close` never wait for the child.

    Parameters
    ----------
    path : path
        The model file; the child loads it with :func:`decoder.model_files.load_model`.
    expected_sha256 : str or None
        The registered SHA-256 the file must have (None: not checked).
    channel_names : sequence of str
        The electrodes in window column order; the model file must have been trained on them.
    n_times : int
        The longest window in samples (the shared array's size and the warm-up window).
    timeout : float
        Seconds :meth:`probabilities` waits for its answer before giving up (no decision).
    start_timeout : float
        Seconds one start may take (spawn, import torch, load, warm up).
    hung_s : float
        A request unanswered for this long makes the child count as hung (restarted).
    child_delays : dict of int to float, optional
        Test hook: ``{request id: seconds}`` makes the child sleep that long before reading that
        request's window (a late answer).
    """

    def __init__(
        self,
        path,
        *,
        expected_sha256: str | None,
        channel_names,
        n_times: int = 1750,
        timeout: float = 0.5,
        start_timeout: float = START_TIMEOUT,
        hung_s: float = HUNG_S,
        child_delays: dict[int, float] | None = None,
    ):
        self.path = str(path)
        self.timeout = float(timeout)
        self.start_timeout = float(start_timeout)
        self.hung_s = float(hung_s)
        self.channel_names = list(channel_names)
        self.n_times = int(n_times)
        self._sha256 = expected_sha256
        self._delays = dict(child_delays) if child_delays else None
        self._lock = threading.Lock()  # one request at a time; guards the current child's pipe
        self._child: _Child | None = None  # set while a started child is ready
        self._next_id = 0
        self._closed = threading.Event()
        self._wake = threading.Event()
        self._reason: str | None = None  # why the last child was replaced
        self.error: str | None = None  #: the model could not be loaded (permanent; no restart)
        self.restarts = 0  #: children replaced after a fault
        self.discarded = 0  #: late answers (for earlier requests) read and thrown away
        self._supervisor = threading.Thread(target=self._supervise, name="mi-teleop-decoder-supervisor", daemon=True)
        self._supervisor.start()

    # ---- state (any thread, never waits) ---------------------------------------------------
    @property
    def ready(self) -> bool:
        """A child is up with the model loaded and warmed up."""
        return self._child is not None and not self._closed.is_set()

    @property
    def pid(self) -> int | None:
        child = self._child
        return child.proc.pid if child is not None else None

    @property
    def next_request_id(self) -> int:
        return self._next_id

    def _not_ready(self) -> str:
        if self._closed.is_set():
            return "the decoder process is closed"
        if self.error:
            return self.error
        if self._reason:
            return f"{self._reason}; it is being restarted (no decision until it is back)"
        return f"the decoder process is still loading {self.path} (no decision until it is ready)"

    def wait_ready(self, timeout: float = START_TIMEOUT) -> None:
        """Block until a child is ready; raises InferenceError with the reason it is not."""
        t_end = time.monotonic() + timeout
        while not self.ready:
            if self.error or self._closed.is_set():
                raise InferenceError(self._not_ready())
            if time.monotonic() > t_end:
                raise InferenceError(f"{self._not_ready()}: not ready within {timeout:g} s")
            time.sleep(0.01)

    # ---- a window ----------------------------------------------------------------------------
    def probabilities(self, window: np.ndarray) -> np.ndarray:
        """Class probabilities of one window, computed by the child from this window.

        Parameters
        ----------
        window : numpy.ndarray
            ``(samples, channels)`` µV, at most ``n_times`` samples, the columns in
            ``channel_names`` order.

        Returns
        -------
        numpy.ndarray
            float32 probabilities in the model's class order.

        Raises
        ------
        InferenceError
            Within about ``timeout``: no child ready (loading, restarting, closed, the model
            unloadable), no answer in time, the child gone, or the model failed (no decision).
        """
        w = np.asarray(window, dtype=np.float32)
        if w.ndim != 2 or w.shape[1] != len(self.channel_names) or not 0 < len(w) <= self.n_times:
            raise InferenceError(
                f"a window of shape {w.shape}: the decoder process takes up to "
                f"({self.n_times}, {len(self.channel_names)})"
            )
        with self._lock:
            child = self._child
            if child is None or self._closed.is_set():
                raise InferenceError(self._not_ready())
            if self._next_id - 1 - child.last_answered >= MAX_UNANSWERED:
                self._retire(child, f"the decoder process left {MAX_UNANSWERED} windows in a row unanswered")
                raise InferenceError(self._not_ready())
            req = self._next_id
            self._next_id += 1
            child.view[: len(w)] = w
            deadline = time.monotonic() + self.timeout
            try:
                child.conn.send_bytes(_REQUEST.pack(req, len(w)))
                child.sent.append((req, time.monotonic()))
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0 or not child.conn.poll(left):
                        raise InferenceError(f"the decoder process gave no answer within {self.timeout:g} s")
                    rid, kind, msg = self._read(child, req)
                    if rid == req:
                        break
            except (EOFError, OSError, struct.error) as e:
                code = child.proc.exitcode
                self._retire(child, f"the decoder process is gone (exit code {code}: {type(e).__name__})")
                raise InferenceError(self._not_ready()) from None
        body = msg[_ANSWER.size :]
        if kind == b"P":
            return np.frombuffer(body, np.float32).copy()
        raise InferenceError(f"the decoder process failed: {body.decode(errors='replace')}")

    def _read(self, child: _Child, want: int | None) -> tuple[int, bytes, bytes]:
        """One answer (the caller holds the lock and knows one is there); any but ``want`` is counted."""
        msg = child.conn.recv_bytes()
        rid, kind = _ANSWER.unpack_from(msg)
        child.answered(rid)
        if rid != want:
            self.discarded += 1  # the late answer for an earlier window: never used
        return rid, kind, msg

    def _drain(self, child: _Child) -> None:
        """Between requests (the supervisor): read and discard late answers already in the pipe,
        so that a child that did answer, late, is not taken for a hung one."""
        if not child.sent or not self._lock.acquire(blocking=False):
            return
        try:
            if self._child is child:
                while child.sent and child.conn.poll(0):
                    self._read(child, None)
        except (EOFError, OSError, struct.error):
            pass  # a dead child: the supervisor sees it end
        finally:
            self._lock.release()

    # ---- the end ----------------------------------------------------------------------------
    def close(self) -> None:
        """Kill the child at once and return (the supervisor reaps it in the background)."""
        if self._closed.is_set():
            return
        self._closed.set()
        child, self._child = self._child, None
        if child is not None:
            self._kill(child)
        self._wake.set()

    @staticmethod
    def _kill(child: _Child) -> None:
        try:
            child.proc.kill()  # SIGKILL / TerminateProcess: returns at once
        except (OSError, ValueError, AttributeError):
            pass

    def _retire(self, child: _Child, reason: str) -> None:
        """Replace ``child`` (any thread, never waits): it is killed now, restarted by the supervisor."""
        if child.retired is None:
            child.retired = reason
            log.warning("%s: restarting it", reason)
        self._reason = reason
        if self._child is child:
            self._child = None
        self._kill(child)
        self._wake.set()

    # ---- the supervisor thread: start, watch, restart, reap ---------------------------------
    def _supervise(self) -> None:
        failed_starts = 0
        while not self._closed.is_set():
            child, problem, permanent = self._start()
            if child is None:
                if self._closed.is_set():
                    break
                failed_starts += 1
                if permanent or failed_starts >= START_ATTEMPTS:
                    self.error = f"the decoder process could not load {self.path}: {problem}"
                    log.error(self.error)
                    break
                log.warning("the decoder process did not start (%s): trying again", problem)
                self._reason = problem
                continue
            failed_starts = 0
            self._child = child
            if self._closed.is_set():  # closed while it was starting
                self._child = None
                self._kill(child)
            self._watch(child)
            self._reap(child)
            if not self._closed.is_set():
                self.restarts += 1

    def _start(self) -> tuple[_Child | None, str, bool]:
        """A new child, once it says it is ready; or (None, why, permanent)."""
        ctx = mp.get_context("spawn")
        n_ch = len(self.channel_names)
        shared = ctx.RawArray("f", self.n_times * n_ch)
        conn, child_end = ctx.Pipe()
        proc = ctx.Process(
            target=_serve,
            args=(child_end, shared, self.path, self._sha256, self.channel_names, self.n_times, self._delays),
            name="mi-teleop-decoder",
            daemon=True,
        )
        try:
            proc.start()
        except Exception as e:
            conn.close()
            child_end.close()
            return None, f"{type(e).__name__}: {e}", False
        child_end.close()
        child = _Child(proc, conn, np.frombuffer(shared, dtype=np.float32).reshape(self.n_times, n_ch), self._next_id)
        t_end = time.monotonic() + self.start_timeout
        msg = None
        try:
            while not self._closed.is_set():
                if conn.poll(0.1):
                    msg = conn.recv_bytes()
                    break
                if time.monotonic() > t_end:
                    msg = f"no answer within {self.start_timeout:g} s".encode()
                    break
        except (EOFError, OSError):
            proc.join(1.0)
            msg = f"it ended while loading the model (exit code {proc.exitcode})".encode()
        if msg is not None and msg[:1] == b"R":
            return child, "", False
        self._reap(child)
        if msg is None:  # closed
            return None, "closed", False
        if msg[:1] == b"E":  # the child's own message: loading this file fails (no restart helps)
            return None, msg[1:].decode(errors="replace"), True
        return None, msg.decode(errors="replace"), False

    def _watch(self, child: _Child) -> None:
        """Until ``child`` is retired or closed: notice it ending or hanging."""
        while not self._closed.is_set() and child.retired is None:
            self._wake.wait(0.1)
            self._wake.clear()
            if self._closed.is_set() or child.retired is not None:
                return
            if not child.proc.is_alive():
                self._retire(child, f"the decoder process ended (exit code {child.proc.exitcode})")
                return
            self._drain(child)
            t = child.oldest_unanswered()
            if t is not None and time.monotonic() - t > self.hung_s:
                self._retire(child, f"the decoder process did not answer for {self.hung_s:g} s")
                return

    def _reap(self, child: _Child) -> None:
        self._kill(child)
        child.proc.join(5.0)
        with self._lock:  # after a request still reading this pipe (it ends at once: the child is dead)
            child.conn.close()
        try:
            child.proc.close()
        except ValueError:  # still running (the kill did not take): leave it to the OS
            pass
