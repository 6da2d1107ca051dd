"""The decoder process (decoder/inference_process.py) with real child processes serving a real
ATCNet file: every answer is the one for its own window (compared with the same window computed
in this process), a late answer is never used, a stopped or killed child never blocks its
caller and is restarted in the background, and the app's side (RobotControl on the GUI thread)
never waits on a stopped child."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import numpy as np
import pytest
import torch

from app.session.live import LiveSession
from app.session.robot_control import RobotControl
from app.storage.study_store import StudyStore, open_session
from decoder.inference_process import InferenceError, InferenceProcess
from decoder.model_files import load_model, save_model
from decoder.models.atcnet import ATCNet
from decoder.training import forward_module
from drivers.eeg import unicorn
from protocols.schema import parse_protocol
from tests.fakes.study_rig import protocol_text, register_model

pytestmark = pytest.mark.timeout(240)

POSIX_ONLY = pytest.mark.skipif(
    sys.platform == "win32",
    reason="SIGSTOP/SIGKILL of a child are POSIX signals; Windows has no way to "
    "stop a process from outside (TerminateProcess is covered by close())",
)
START_S = 120.0  # a spawn child importing torch on a loaded 2-core machine


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """A real ATCNet file (seeded random weights) and its SHA-256."""
    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("model") / "atcnet.pt"
    sha = save_model(path, ATCNet(n_chans=16, n_outputs=4, n_times=1750), channel_names=unicorn.CHANNEL_NAMES)
    return path, sha


@pytest.fixture(scope="module")
def windows(model_file):
    """Eight windows whose probabilities clearly differ, and each one's probabilities computed in
    this process from the same file the way the child does (load_model, forward_module)."""
    path, sha = model_file
    rng = np.random.default_rng(7)
    ws = [(rng.normal(0, 10.0 + 6 * k, (1750, 16)) + rng.normal(0, 20, 16)).astype(np.float32) for k in range(8)]
    model, _ = load_model(path, expected_sha256=sha, channel_names=unicorn.CHANNEL_NAMES)
    forward = forward_module(model)
    ref = []
    with torch.inference_mode():
        for w in ws:
            x = torch.from_numpy(np.ascontiguousarray(w.T))[None]
            ref.append(torch.softmax(forward(x).float(), dim=1)[0].numpy())
    for i in range(len(ws)):  # the test can tell one window's answer from another's
        for j in range(i):
            assert np.abs(ref[i] - ref[j]).max() > 1e-3, (i, j)
    return ws, ref


def own_answer(p, k, ref) -> bool:
    """``p`` is window k's answer and no other window's."""
    return np.allclose(p, ref[k], atol=1e-5) and all(
        not np.allclose(p, r, atol=1e-5) for j, r in enumerate(ref) if j != k
    )


def started(path, sha, **kw) -> InferenceProcess:
    backend = InferenceProcess(path, expected_sha256=sha, channel_names=unicorn.CHANNEL_NAMES, **kw)
    backend.wait_ready(START_S)
    return backend


def wait_until(cond, timeout):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def answers_again(backend, ws, ref, timeout=START_S) -> list[str]:
    """Ask for window 0 until the (restarted) process answers; returns the errors until then."""
    errors = []
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            p = backend.probabilities(ws[0])
        except InferenceError as e:
            errors.append(str(e))
            time.sleep(0.2)
            continue
        assert own_answer(p, 0, ref)
        return errors
    raise AssertionError(f"no answer within {timeout} s: {errors[-3:]}")


def test_a_late_answer_is_never_used_and_the_next_windows_get_their_own(model_file, windows):
    path, sha = model_file
    ws, ref = windows
    # requests 2 and 5 are answered 2 s late (after their 1.5 s timeout)
    backend = started(path, sha, timeout=1.5, hung_s=60.0, child_delays={2: 2.0, 5: 2.0})
    try:
        assert backend.next_request_id == 0
        out = {}
        for k in range(8):
            try:
                out[k] = backend.probabilities(ws[k])
            except InferenceError as e:
                out[k] = e
            if k == 5:  # let the late answer reach the pipe before the next request (the reviewer's case)
                time.sleep(1.0)
        for k in (2, 5):
            assert isinstance(out[k], InferenceError) and "no answer within 1.5 s" in str(out[k])
        for k in (0, 1, 3, 4, 6, 7):  # window 3 waits while the late answer for 2 arrives; 6 finds 5's waiting
            assert not isinstance(out[k], Exception), (k, out[k])
            assert own_answer(out[k], k, ref), k
        assert backend.discarded == 2  # both late answers were read, and thrown away
        assert backend.restarts == 0  # a slow answer is drained, not a reason to restart
    finally:
        backend.close()


def test_a_late_answer_between_windows_is_drained_not_taken_for_a_hang(model_file, windows):
    path, sha = model_file
    ws, ref = windows
    backend = started(path, sha, timeout=0.5, hung_s=4.0, child_delays={1: 1.0})
    try:
        pid = backend.pid
        assert own_answer(backend.probabilities(ws[0]), 0, ref)
        with pytest.raises(InferenceError, match="no answer within 0.5 s"):
            backend.probabilities(ws[1])
        # no more windows (between runs): the answer, 1 s late, is read and thrown away by the supervisor
        assert wait_until(lambda: backend.discarded == 1, 10)
        time.sleep(4.0)  # past hung_s since the late request: still the same process
        assert backend.ready and backend.pid == pid and backend.restarts == 0
        assert own_answer(backend.probabilities(ws[2]), 2, ref)
    finally:
        backend.close()


@POSIX_ONLY
def test_a_stopped_child_never_blocks_the_caller_and_is_restarted(model_file, windows):
    path, sha = model_file
    ws, ref = windows
    backend = started(path, sha, timeout=0.5, hung_s=2.0)
    pid0 = backend.pid
    try:
        assert own_answer(backend.probabilities(ws[1]), 1, ref)
        os.kill(pid0, signal.SIGSTOP)
        t = time.monotonic()
        with pytest.raises(InferenceError, match="no answer within 0.5 s"):
            backend.probabilities(ws[2])
        assert time.monotonic() - t < 1.5  # its timeout, and a loaded machine's slack
        # unanswered for 2 s: hung. It is killed and a new one started in the background; until it is
        # ready every window is no decision, and says why
        assert wait_until(lambda: not backend.ready, 10)
        with pytest.raises(InferenceError, match="did not answer for 2 s; it is being restarted"):
            backend.probabilities(ws[2])
        assert wait_until(lambda: gone(pid0), 10)  # killed while stopped, and reaped
        answers_again(backend, ws, ref)
        assert backend.pid != pid0 and backend.restarts == 1
        for k in (3, 4):
            assert own_answer(backend.probabilities(ws[k]), k, ref)
        # close() with a stopped child returns at once and kills it
        pid1 = backend.pid
        os.kill(pid1, signal.SIGSTOP)
        t = time.monotonic()
        backend.close()
        assert time.monotonic() - t < 0.5
        assert wait_until(lambda: gone(pid1), 10)
        with pytest.raises(InferenceError, match="closed"):
            backend.probabilities(ws[0])
    finally:
        backend.close()
        if not gone(pid0):
            os.kill(pid0, signal.SIGCONT)


@POSIX_ONLY
def test_close_ends_a_request_waiting_on_a_stopped_child(model_file, windows):
    path, sha = model_file
    ws, ref = windows
    backend = started(path, sha, timeout=60.0, hung_s=120.0)
    pid = backend.pid
    os.kill(pid, signal.SIGSTOP)
    outcome = []

    def ask():
        try:
            outcome.append(backend.probabilities(ws[0]))
        except InferenceError as e:
            outcome.append(e)

    asker = threading.Thread(target=ask)
    asker.start()
    time.sleep(0.3)  # the request is sent and waits (its timeout is 60 s)
    t = time.monotonic()
    backend.close()
    assert time.monotonic() - t < 0.5
    asker.join(5.0)  # the child is killed: the pipe breaks, the wait ends
    assert not asker.is_alive() and isinstance(outcome[0], InferenceError), outcome
    assert wait_until(lambda: gone(pid), 10)


@POSIX_ONLY
def test_a_killed_child_is_restarted_in_the_background(model_file, windows):
    path, sha = model_file
    ws, ref = windows
    backend = started(path, sha, timeout=0.5)
    try:
        pid0 = backend.pid
        assert own_answer(backend.probabilities(ws[5]), 5, ref)
        os.kill(pid0, signal.SIGKILL)
        # noticed without any request; no decision until the new process is ready
        assert wait_until(lambda: not backend.ready, 10)
        with pytest.raises(InferenceError, match=r"ended \(exit code -9\); it is being restarted"):
            backend.probabilities(ws[5])
        assert wait_until(lambda: backend.ready, START_S)  # restarted by itself
        assert backend.pid != pid0 and backend.restarts == 1
        for k in (6, 7, 0):
            assert own_answer(backend.probabilities(ws[k]), k, ref)
        # killed between windows while the caller is inside a request: that window fails, then it is back
        os.kill(backend.pid, signal.SIGKILL)
        errors = answers_again(backend, ws, ref)
        assert errors and all("decoder process" in e for e in errors)
        assert backend.restarts == 2
    finally:
        backend.close()


def test_a_model_the_child_cannot_load_is_an_error_not_a_restart_loop(model_file, windows):
    path, _sha = model_file
    ws, _ref = windows
    backend = InferenceProcess(path, expected_sha256="0" * 64, channel_names=unicorn.CHANNEL_NAMES)
    try:
        with pytest.raises(InferenceError, match="could not load"):
            backend.wait_ready(START_S)
        assert "SHA-256" in (backend.error or ""), backend.error  # the file check, in the child
        with pytest.raises(InferenceError, match="could not load"):
            backend.probabilities(ws[0])
        assert backend.restarts == 0 and not backend.ready
    finally:
        backend.close()


@POSIX_ONLY
def test_robot_control_on_the_gui_thread_never_waits_on_a_stopped_decoder_process(
    qtbot, tmp_path, serials, monkeypatch
):
    import app.training.job as training_job

    checks = []  # load_model checks the file in this process first (seconds on a loaded machine): not timed
    load_registered = training_job.load_registered

    def timed_checks(*a, **k):
        t = time.monotonic()
        try:
            return load_registered(*a, **k)
        finally:
            checks.append(time.monotonic() - t)

    monkeypatch.setattr(training_job, "load_registered", timed_checks)
    live = LiveSession(serials, tmp_path / "data", markers=False)
    protocol = parse_protocol(protocol_text(), "online.yaml")
    sid, _seed, _ = open_session(live.db, "P09", 0, protocol, serials, seed=9)
    live.session_id = sid
    sent = []

    class Sink:
        def command(self, command, source, hold=None):
            sent.append((command, source))

    rc = RobotControl(live, Sink(), StudyStore(live.db, sid), protocol, "P09", 0)
    pids = []
    try:
        first = register_model(live, "P09")
        t = time.monotonic()
        assert rc.load_model(first) is None
        assert time.monotonic() - t - checks[-1] < 0.5  # the process starts in the background
        assert not rc.ready
        qtbot.waitUntil(lambda: rc.ready, timeout=int(START_S * 1000))
        pids.append(rc._backend.pid)
        os.kill(pids[-1], signal.SIGSTOP)
        # another model: the stopped process is replaced without waiting for it
        second = register_model(live, "P09", bias_to="K")
        t = time.monotonic()
        assert rc.load_model(second) is None
        assert time.monotonic() - t - checks[-1] < 0.5
        assert rc.model_row["id"] == second
        assert wait_until(lambda: gone(pids[0]), 10)
        qtbot.waitUntil(lambda: rc.ready, timeout=int(START_S * 1000))
        pids.append(rc._backend.pid)
        os.kill(pids[-1], signal.SIGSTOP)
        t = time.monotonic()
        rc.close()
        assert time.monotonic() - t < 1.0
        assert wait_until(lambda: gone(pids[1]), 10)
    finally:
        rc.close()
        for pid in pids:
            if not gone(pid):
                os.kill(pid, signal.SIGCONT)
        live.close()
