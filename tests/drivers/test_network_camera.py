"""The network camera: H.264 over RTP on loopback, decoded by StreamCamera (real PyAV, no mocks).

A PatternSender (tests/fakes/camera.py) encodes frames with libx264 (zerolatency, ultrafast, GOP 15, 640 x 480 at
30 fps) whose picture carries the frame number, and sends them as RTP to a free UDP port; a
StreamCamera opened from a generated SDP file receives them.
"""

import time

import numpy as np
import pytest

from drivers.robot.sim import SimulatedRobot
from drivers.video.network import StreamCamera, go1_sdp, open_camera, write_sdp
from drivers.video.simcam import SimulatedCamera
from drivers.video.source import VideoSource
from tests.fakes.camera import (
    PatternSender,
    draw_pattern,
    free_rtp_port,
    pattern_colours,
    read_pattern,
    write_pattern_video,
)

pytestmark = pytest.mark.timeout(60)


def wait_for(cond, timeout: float, step: float = 0.02) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


@pytest.fixture
def port():
    return free_rtp_port()


@pytest.fixture
def cameras():
    """Cameras and senders to stop whatever happens."""
    made = []
    yield made
    for c in reversed(made):
        c.stop()


def rtp_camera(tmp_path, port, cameras, **kw) -> StreamCamera:
    cam = open_camera(str(write_sdp(tmp_path / "cam.sdp", port)), **kw)
    cameras.append(cam)
    return cam


def sender(port, cameras, **kw) -> PatternSender:
    s = PatternSender(f"rtp://127.0.0.1:{port}", **kw)
    cameras.append(s)
    s.start()
    assert s.last_error is None, s.last_error
    return s


def test_sdp_text(tmp_path):
    sdp = go1_sdp(9201)
    lines = sdp.splitlines()
    assert "m=video 9201 RTP/AVP 96" in lines
    assert "a=rtpmap:96 H264/90000" in lines and "a=fmtp:96 packetization-mode=1" in lines
    assert "c=IN IP4 0.0.0.0" in lines
    assert "m=video 5000 RTP/AVP 97" in go1_sdp(5000, 97)
    p = write_sdp(tmp_path / "x.sdp", 6000)
    assert p.read_bytes().decode() == go1_sdp(6000)
    with pytest.raises(ValueError, match="port"):
        go1_sdp(70000)
    with pytest.raises(ValueError, match="payload type"):
        go1_sdp(9201, payload_type=33)


def test_pattern_survives_h264_round_trip():
    img = draw_pattern(12345)
    assert img.shape == (480, 640, 3) and read_pattern(img) == 12345
    assert read_pattern(np.full((480, 640, 3), 128, np.uint8)) is None


def test_rtp_stream_shows_the_newest_frame(tmp_path, port, cameras):
    cam = rtp_camera(tmp_path, port, cameras, size=(320, 240))
    assert isinstance(cam, (StreamCamera, VideoSource))
    assert cam.size == (320, 240) and cam.fps == 30.0  # expected size until the first frame
    cam.start()
    cam.start()  # idempotent
    assert cam.state == "connecting" and cam.latest() is None
    snd = sender(port, cameras)
    assert wait_for(lambda: cam.latest() is not None, 8.0), cam.message
    assert cam.state == "streaming" and "cam.sdp" in cam.message

    f = cam.latest()
    assert cam.size == (640, 480) == f.size
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
    assert f.image.flags.c_contiguous and not f.image.flags.writeable
    (r, g, b) = pattern_colours(f.image)  # RGB order, not BGR
    assert r[0] > 200 > 60 > max(r[1], r[2]) and g[1] > 200 > 60 > max(g[0], g[2]) and b[2] > 200 > 60 > max(b[:2])

    # poll like the participant screen for 2 s: every frame read back, newest only, young
    seen, ages, lags = [], [], []
    t_end = time.monotonic() + 2.0
    last = -1
    while time.monotonic() < t_end:
        f = cam.latest()
        if f.index != last:
            last = f.index
            number = read_pattern(f.image)
            assert number is not None, f"frame {f.index} does not show a frame number"
            seen.append((f.index, number))
            ages.append(f.age())
            lags.append(snd.last_index - number)  # frames sent since the one on screen
        time.sleep(0.005)
    idx = np.array(seen)
    assert len(seen) >= 40, len(seen)  # ~60 at 30 fps
    assert np.all(np.diff(idx[:, 0]) > 0) and np.all(np.diff(idx[:, 1]) > 0)
    # the number drawn in the picture advances with the decoded-frame count: no frame lost
    # or shown twice on loopback (allow one hiccup)
    offsets = idx[:, 1] - idx[:, 0]
    assert np.mean(offsets == np.median(offsets)) > 0.95, offsets
    assert max(ages) < 0.5, ages
    assert np.median(lags) <= 2 and max(lags) <= 6, lags  # no backlog
    st = cam.stats()
    assert 20 < st["fps"] < 40 and st["age_ms_median"] < 100 and st["decode_cpu_s"] > 0, st
    assert cam.frames_decoded >= len(seen) and cam.decode_errors <= 3
    t = time.monotonic()
    cam.stop()
    cam.stop()
    assert time.monotonic() - t < 1.0 and not cam.running
    assert cam.latest() is not None  # the last frame stays


def test_lost_when_the_sender_stops_and_recovers(tmp_path, port, cameras):
    cam = rtp_camera(tmp_path, port, cameras)
    cam.start()
    snd = sender(port, cameras)
    assert wait_for(lambda: cam.state == "streaming", 8.0), cam.message
    snd.stop()
    t_stop = time.monotonic()
    assert wait_for(lambda: cam.state == "lost", 4.0), cam.message
    assert 1.5 < time.monotonic() - t_stop < 3.5
    assert "no video from" in cam.message and str(tmp_path / "cam.sdp") in cam.message and "2.0 s" in cam.message
    before = cam.latest()
    assert before is not None  # still shown while lost
    snd2 = sender(port, cameras, first_index=5000)
    assert wait_for(lambda: cam.state == "streaming", 6.0), cam.message
    assert wait_for(lambda: (read_pattern(cam.latest().image) or 0) >= 5000, 2.0)
    assert cam.latest().index > before.index  # the index keeps counting
    assert snd2.last_index - read_pattern(cam.latest().image) <= 6
    assert cam.reconnects >= 1


def test_restart_after_stop(tmp_path, port, cameras):
    cam = rtp_camera(tmp_path, port, cameras)
    cam.start()
    sender(port, cameras)
    assert wait_for(lambda: cam.state == "streaming", 8.0), cam.message
    cam.stop()
    n = cam.frames_decoded
    cam.start()  # same port again: the new thread waits for the old one to let it go
    assert wait_for(lambda: cam.frames_decoded > n + 10, 6.0), cam.message
    assert cam.state == "streaming"


def test_nothing_sent_stop_is_prompt_and_state_is_lost(tmp_path, port, cameras):
    cam = rtp_camera(tmp_path, port, cameras)
    cam.start()
    time.sleep(0.3)  # av.open is now waiting for packets
    assert cam.state == "connecting" and cam.latest() is None
    t = time.monotonic()
    cam.stop()
    assert time.monotonic() - t < 1.0
    cam.start()
    assert wait_for(lambda: cam.state == "lost", 3.5), cam.message
    assert cam.message == f"no video from RTP SDP {tmp_path / 'cam.sdp'} for 2.0 s"
    t = time.monotonic()
    cam.stop()
    assert time.monotonic() - t < 1.0


def test_bad_specs_give_clear_errors(tmp_path, cameras):
    with pytest.raises(ValueError, match="'sim'.*robot"):
        open_camera("sim")
    with pytest.raises(FileNotFoundError, match="nowhere.sdp"):
        open_camera(str(tmp_path / "nowhere.sdp"))
    with pytest.raises(ValueError, match="'simm'"):
        open_camera("simm")
    with pytest.raises(FileNotFoundError, match="clip.mp4"):
        open_camera(str(tmp_path / "clip.mp4"))
    with pytest.raises(ValueError, match="go1:x"):
        open_camera("go1:x")
    with pytest.raises(ValueError, match="empty"):
        open_camera(" ")
    assert isinstance(open_camera("sim", robot=SimulatedRobot(realtime=False)), SimulatedCamera)
    go1 = open_camera("go1")
    assert isinstance(go1, StreamCamera) and "9201" in go1.name and go1.format == "sdp"
    assert "m=video 9201 RTP/AVP 96" in open(go1.url).read()
    assert "9300" in open_camera("go1:9300").name


def test_missing_device_and_file_report_the_problem(tmp_path, cameras):
    cam = open_camera("/dev/video99")
    cameras.append(cam)
    cam.start()
    assert wait_for(lambda: cam.state == "error", 3.0), cam.message
    assert cam.message == "cannot open webcam /dev/video99: No such file or directory"
    assert isinstance(cam.last_error, OSError)
    sdp = StreamCamera(str(tmp_path / "gone.sdp"))
    cameras.append(sdp)
    sdp.start()
    assert wait_for(lambda: sdp.state == "error", 3.0), sdp.message
    assert sdp.message.startswith(f"cannot open RTP SDP {tmp_path / 'gone.sdp'}: ")
    url = StreamCamera("rtsp://user:secret@127.0.0.1:1/stream", timeout=0.5)
    assert "secret" not in url.name and "user:***@127.0.0.1:1" in url.name


def test_video_file_plays_at_its_frame_rate(tmp_path, cameras):
    path = write_pattern_video(tmp_path / "clip.mp4", frames=45, fps=30)
    for spec in (str(path), f"file:{path}"):
        cam = open_camera(spec)
        cameras.append(cam)
        cam.start()
        assert wait_for(lambda cam=cam: cam.latest() is not None, 5.0), cam.message
        t0, n0 = time.monotonic(), cam.frames_decoded
        time.sleep(0.5)
        rate = (cam.frames_decoded - n0) / (time.monotonic() - t0)
        assert 15 < rate < 45, rate  # paced like a camera, not decoded in a burst
        f = cam.latest()
        assert f.size == (640, 480) and cam.fps == pytest.approx(30.0)
        assert read_pattern(f.image) == f.index % 45  # plays from frame 0
        cam.stop()


def test_the_rtp_stream_is_shown_on_the_participant_screen_under_the_cue(qtbot, tmp_path, port, cameras, serials):
    """The study window's participant screen shows the decoded RTP frames (the newest one) with
    the crosshair and the cue arrow drawn over them."""
    from PySide6 import QtGui

    from app.session.live import LiveSession
    from app.windows.study_window import StudyWindow

    cam = rtp_camera(tmp_path, port, cameras)
    cam.start()
    sender = PatternSender(f"rtp://127.0.0.1:{port}")
    cameras.append(sender)
    sender.start()
    live = LiveSession(serials, tmp_path / "data", markers=False).start()
    win = StudyWindow(live, video=cam)
    qtbot.addWidget(win)
    try:
        screen = win.participant
        screen.resize(640, 480)  # the frame's size: shown 1:1
        screen.show()
        screen.set_cue("R")  # the arrow for right-hand imagery
        qtbot.waitUntil(lambda: win._frame_index >= 10, timeout=10000)
        img = screen.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
        arr = np.frombuffer(img.constBits(), np.uint8).reshape(img.height(), img.bytesPerLine())[:, : 640 * 3]
        arr = arr.reshape(img.height(), 640, 3)
        shown = read_pattern(arr)
        assert shown is not None and abs(shown - sender.last_index) <= 3  # the newest frame, not a backlog
        centre = arr[236:244, 316:324].reshape(-1, 3)
        assert (centre.min(axis=1) > 200).any()  # the white crosshair is drawn over the picture
        yellow = arr[236:244, 330:380].reshape(-1, 3)
        assert ((yellow[:, 0] > 200) & (yellow[:, 1] > 170) & (yellow[:, 2] < 80)).any()  # the arrow, pointing right
    finally:
        win.close()
        live.close()


def test_a_stream_held_in_the_studys_quiet_windows_decodes_nothing_then_catches_up_losing_no_frame(
    tmp_path, port, cameras
):
    """The study holds the camera for ~0.12 s around each decision: its packets wait in the
    socket meanwhile and are all decoded once the hold ends (no frame lost, no lasting backlog)."""
    cam = rtp_camera(tmp_path, port, cameras)
    cam.start()
    snd = sender(port, cameras)
    assert wait_for(lambda: cam.latest() is not None, 8.0), cam.message
    period, held = 0.5, 0.12
    t0 = time.monotonic()
    cam.hold = lambda: (time.monotonic() - t0) % period < held
    seen, lags, last = [], [], -1
    while time.monotonic() - t0 < 3.0:
        f = cam.latest()
        if f.index != last:
            last = f.index
            seen.append((f.index, read_pattern(f.image)))
            lags.append(snd.last_index - seen[-1][1])
        time.sleep(0.005)
    cam.hold = None
    idx = np.array(seen)
    offsets = idx[:, 1] - idx[:, 0]
    assert np.mean(offsets == np.median(offsets)) > 0.9, offsets  # every frame decoded, in order
    assert np.median(lags) <= 2 and max(lags) <= 10, lags  # it catches up after each hold
    # decoding waited: a picture made well inside a hold can only be one already being decoded
    published = [t - t0 for t in list(cam._frame_times) if t > t0]
    inside = [t for t in published if 0.03 < t % period < held]
    assert len(inside) <= int(3.0 / period), (inside, len(published))
    assert len(published) >= 45  # 30 fps for 3 s, held 24% of the time, still all decoded
