"""The robot's head camera over the network (RTP/H.264), or any FFmpeg source, decoded with PyAV.

:class:`StreamCamera` is a :class:`~drivers.video.source.VideoSource`. The Go1's head camera
(UnitreecameraSDK) sends H.264 over RTP/UDP, the front camera to UDP port 9201 by default;
an RTP stream with a dynamic payload type can only be received with an SDP description
(:func:`go1_sdp`, :func:`write_sdp`). The same class also opens any FFmpeg URL (``rtsp://``,
``http://``, ``udp://`` MPEG-TS, a video file) and webcams (``/dev/videoN`` through
Video4Linux2). :func:`open_camera` turns a command-line spec (``sim``, ``go1``, an ``.sdp``
file, a webcam, a URL) into a source.

How it works
------------
* One daemon thread per camera opens the source (``av.open``), demuxes, decodes and converts
  each picture to RGB (``rgb24``), and keeps only the newest :class:`Frame`. The caller's
  thread never blocks: opening an RTP stream waits until packets arrive.
* Low latency: for RTP the reordering queue is off (``reorder_queue_size=0``: a lost packet
  is not waited for) and stream probing stops at the first packet (``probesize=32``,
  ``analyzeduration=0``: the SDP already says it is H.264, the size comes in-band with the
  first keyframe); the decoder runs with ``AV_CODEC_FLAG_LOW_DELAY`` and slice threads only
  (frame threads add a frame of delay per thread), one thread by default. ``fflags=nobuffer``
  is *not* set: it only throws away the packets read while probing (the first keyframe of an
  RTP stream, the first GOP of a file), it does not change the steady-state latency.
* ``Frame.t_capture`` is ``time.monotonic()`` when the picture's packet was demuxed (the best
  estimate PyAV gives for a network camera). FFmpeg's H.264 parser hands a picture over only
  when the next one begins, so for RTP that is one frame period (33 ms at 30 fps) after its
  UDP packets arrived, and ``Frame.age()`` does not include that hold;
  ``benchmarks/camera_decode.py`` measures the end-to-end latency, which does.
* Timeouts go through FFmpeg's interrupt callback (``av.open(..., timeout=(open, read))``).
  For packet sources (SDP/RTP/UDP) the thread waits in short slices (0.5 s to open, 0.25 s per
  read) and resumes after each, so :meth:`StreamCamera.stop` is honoured within ~0.5 s even
  while nothing arrives; other sources use ``open_timeout`` (5 s) and ``timeout``, and
  :meth:`~StreamCamera.stop` still returns after at most ~1 s (the thread finishes on its
  own; a later :meth:`~StreamCamera.start` waits for it before reopening).
* Recovery: no decoded picture for ``timeout`` (2 s) -> ``state`` ``"lost"``, the source is
  closed and reopened until video comes back. An error opening or reading (missing file,
  refused connection, no video stream) -> ``"error"``, retried every ``retry_interval``. End of
  stream (a file, a server hanging up) -> ``"lost"`` and reopened (a file plays again).
  Local video files are paced at their frame rate (``realtime``), like a camera.

Rules
-----
* ``state`` is ``"connecting"`` (started, no picture yet), ``"streaming"``, ``"lost"`` or
  ``"error"``; ``message`` says what happened naming the source (``"no video from RTP SDP
  /x.sdp for 2.0 s"``, ``"cannot open webcam /dev/video0: No such file or directory"``);
  ``last_error`` is the last exception. ``frames_decoded``, ``decode_errors`` and
  :meth:`~StreamCamera.stats` (frame age, decode CPU) are for diagnostics.
* ``size`` is the configured size until the first picture, then the real one; ``fps`` is the
  stream's average rate when the container knows it (files), else the configured one.
* ``Frame.index`` keeps counting across reconnects and restarts.

The fake Go1 camera that the tests and ``benchmarks/camera_decode.py`` stream to it (a test
pattern sent as RTP/H.264) lives in ``tests/fakes/camera.py``.
"""

from __future__ import annotations

import collections
import hashlib
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import av
import av.error
import numpy as np

from .source import Frame, VideoSource

#: UDP port of the Go1's front head camera (UnitreecameraSDK)
GO1_PORT = 9201
STATES = ("connecting", "streaming", "lost", "error")

#: options for an SDP/RTP source (demuxer + UDP); see the module docstring
SDP_OPTIONS = {
    "protocol_whitelist": "file,udp,rtp",
    "reorder_queue_size": "0",
    "probesize": "32",
    "analyzeduration": "0",
}
#: options for a raw udp:// or rtp:// URL (e.g. MPEG-TS over UDP needs a little probing)
UDP_OPTIONS = {"probesize": "500000", "analyzeduration": "500000", "overrun_nonfatal": "1"}
#: options for everything else (files, rtsp, http, webcams)
DEFAULT_OPTIONS: dict[str, str] = {}

#: interrupt slices for packet sources: open, read (s)
OPEN_SLICE, READ_SLICE = 0.5, 0.25
#: how long stop() waits for the thread (s)
STOP_WAIT = 0.9


# --------------------------------------------------------------------------- SDP


def go1_sdp(port: int = GO1_PORT, payload_type: int = 96, address: str = "0.0.0.0") -> str:
    """An SDP description for receiving H.264 over RTP on UDP ``port`` (RTCP on ``port + 1``).

    ``address`` is where to listen: ``0.0.0.0`` any local interface, a multicast group to join
    one. ``packetization-mode=1`` (single NAL units, STAP-A, FU-A) is what gstreamer's
    rtph264pay and FFmpeg's RTP muxer send; the parameter sets come in-band."""
    port, payload_type = int(port), int(payload_type)
    if not 1 <= port <= 65534:
        raise ValueError(f"RTP port must be in [1, 65534] (RTCP uses port + 1), not {port}")
    if not 96 <= payload_type <= 127:
        raise ValueError(f"an H.264 RTP payload type is dynamic, in [96, 127], not {payload_type}")
    pt = payload_type
    return (
        "v=0\r\n"
        f"o=- 0 0 IN IP4 {address}\r\n"
        "s=Unitree Go1 head camera\r\n"
        f"c=IN IP4 {address}\r\n"
        "t=0 0\r\n"
        f"m=video {port} RTP/AVP {pt}\r\n"
        f"a=rtpmap:{pt} H264/90000\r\n"
        f"a=fmtp:{pt} packetization-mode=1\r\n"
    )


def write_sdp(path: str | os.PathLike, port: int = GO1_PORT, payload_type: int = 96, address: str = "0.0.0.0") -> Path:
    """Write :func:`go1_sdp` to ``path`` (atomically) and return the path."""
    path = Path(path)
    text = go1_sdp(port, payload_type, address)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(text.encode())
    os.replace(tmp, path)
    return path


def _temp_sdp(port: int, payload_type: int, address: str) -> Path:
    """A generated SDP file in the temp dir, named after its content (shared, never stale)."""
    text = go1_sdp(port, payload_type, address)
    digest = hashlib.sha1(text.encode()).hexdigest()[:10]
    path = Path(tempfile.gettempdir()) / f"mi-teleop-rtp-{port}-{digest}.sdp"
    if not (path.is_file() and path.read_bytes() == text.encode()):
        write_sdp(path, port, payload_type, address)
    return path


# --------------------------------------------------------------------------- helpers


def _redact(url: str) -> str:
    """``url`` without a password (messages and logs must not show credentials)."""
    try:
        parts = urlsplit(url)
    except ValueError:
        return url
    if parts.password is None:
        return url
    host = parts.hostname or ""
    if parts.port:
        host += f":{parts.port}"
    return urlunsplit(parts._replace(netloc=f"{parts.username}:***@{host}"))


def _reason(exc: BaseException) -> str:
    """The human part of an exception: FFmpeg's/OS's error text, else the message."""
    text = getattr(exc, "strerror", None)
    if isinstance(exc, av.error.FFmpegError) and text:
        return str(text)
    if isinstance(exc, OSError) and text:
        return str(text)
    return str(exc) or type(exc).__name__


def _set_low_delay(cc) -> None:
    """``AV_CODEC_FLAG_LOW_DELAY`` on a codec context (PyAV >= 13: ``Flags``; before: a bool)."""
    flags = getattr(av.codec.context, "Flags", None)
    if flags is not None and isinstance(cc.flags, int) and hasattr(flags, "low_delay"):
        cc.flags = cc.flags | int(flags.low_delay)
    else:  # pragma: no cover - older PyAV
        cc.low_delay = True


def _is_packet_source(url: str, format: str | None) -> bool:
    """Sources whose reads are whole datagrams, so an interrupted wait can be resumed."""
    return format in ("sdp", "rtp") or url.lower().startswith(("rtp://", "udp://")) or url.lower().endswith(".sdp")


# --------------------------------------------------------------------------- the camera


class StreamCamera(VideoSource):
    """A camera decoded by PyAV in its own thread: an SDP file, an FFmpeg URL or a webcam.

    ``url`` and ``format`` go to ``av.open``; ``options`` are merged over the defaults for the
    kind of source (a value ``None`` removes a default). ``name`` is how messages call the
    source (default: the URL without a password). ``size``/``fps`` are the expected values
    until the stream says otherwise. ``on_frame(frame)`` is called in the decoding thread for
    each new frame (keep it short; exceptions go to ``last_error``)."""

    def __init__(
        self,
        url: str | os.PathLike,
        *,
        format: str | None = None,
        options: dict[str, str | None] | None = None,
        name: str | None = None,
        size: tuple[int, int] = (640, 480),
        fps: float = 30.0,
        timeout: float = 2.0,
        open_timeout: float | None = None,
        retry_interval: float = 0.5,
        realtime: bool | None = None,
        decoder_threads: int = 1,
        low_delay: bool = True,
        on_frame: Callable[[Frame], None] | None = None,
    ):
        url = os.fspath(url)
        if not url:
            raise ValueError("StreamCamera needs a URL, a file or a device")
        if not 0 < fps <= 240:
            raise ValueError(f"fps must be in (0, 240], not {fps}")
        if timeout <= 0 or retry_interval < 0:
            raise ValueError("timeout must be > 0 and retry_interval >= 0")
        w, h = (int(v) for v in size)
        if w < 1 or h < 1:
            raise ValueError(f"size must be positive, not {size}")
        if format is None and url.lower().endswith(".sdp") and "://" not in url:
            format = "sdp"
        self.url = url
        self.format = format
        self.name = name or (f"RTP SDP {url}" if format == "sdp" else _redact(url))
        packet = _is_packet_source(url, format)
        defaults = SDP_OPTIONS if format == "sdp" else UDP_OPTIONS if packet else DEFAULT_OPTIONS
        merged = {**defaults, **(options or {})}
        self.options = {k: str(v) for k, v in merged.items() if v is not None}
        self.timeout = float(timeout)
        self.retry_interval = float(retry_interval)
        self._packet = packet
        if packet:
            self._open_timeout = min(OPEN_SLICE, self.timeout) if open_timeout is None else float(open_timeout)
            self._read_timeout = min(READ_SLICE, self.timeout)
        else:
            self._open_timeout = max(5.0, self.timeout) if open_timeout is None else float(open_timeout)
            self._read_timeout = self.timeout
        if realtime is None:
            local = url[7:] if url.startswith("file://") else url[5:] if url.startswith("file:") else url
            realtime = format != "sdp" and os.path.isfile(local)
        self.realtime = bool(realtime)
        self.decoder_threads = max(1, int(decoder_threads))
        self.low_delay = bool(low_delay)
        self.on_frame = on_frame

        self._size = (w, h)
        self._fps = float(fps)
        self._lock = threading.Lock()
        self._latest: Frame | None = None
        self._count = 0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state = "connecting"
        self._message = f"not started ({self.name})"
        #: the last exception raised opening, reading or decoding the source
        self.last_error: BaseException | None = None
        self.decode_errors = 0
        self.reconnects = 0
        self.packets = 0
        #: thread CPU (s) spent decoding and converting to RGB, and in the thread in all
        self.decode_cpu_s = 0.0
        self.thread_cpu_s = 0.0
        self._ages: collections.deque[float] = collections.deque(maxlen=300)
        self._decode_times: collections.deque[float] = collections.deque(maxlen=300)
        self._frame_times: collections.deque[float] = collections.deque(maxlen=120)
        self._last_video = time.monotonic()

    # ----------------------------------------------------------------- constructors

    @classmethod
    def from_sdp(cls, path: str | os.PathLike, **kw) -> StreamCamera:
        """An RTP stream described by an SDP file (which must exist)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"SDP file {path} does not exist")
        return cls(str(path), format="sdp", **kw)

    @classmethod
    def go1(cls, port: int = GO1_PORT, payload_type: int = 96, address: str = "0.0.0.0", **kw) -> StreamCamera:
        """The Go1 head camera: H.264 over RTP on UDP ``port`` (a generated SDP in the temp dir)."""
        sdp = _temp_sdp(port, payload_type, address)
        kw.setdefault("name", f"Go1 camera (RTP/H.264 on UDP port {port})")
        return cls(str(sdp), format="sdp", **kw)

    @classmethod
    def webcam(
        cls,
        device: str | int = 0,
        *,
        size: tuple[int, int] | None = None,
        fps: float | None = None,
        input_format: str | None = None,
        **kw,
    ) -> StreamCamera:
        """A local webcam: ``/dev/videoN`` or an index (Video4Linux2 on Linux, AVFoundation on
        macOS). ``size``, ``fps`` and ``input_format`` (e.g. ``"mjpeg"``) are requested from
        the device when given."""
        dev = str(device)
        options = dict(kw.pop("options", None) or {})
        if sys.platform.startswith("linux"):
            fmt = "v4l2"
            if dev.isdigit():
                dev = f"/dev/video{dev}"
            if input_format:
                options.setdefault("input_format", input_format)
        elif sys.platform == "darwin":
            fmt = "avfoundation"
            if input_format:
                options.setdefault("pixel_format", input_format)
        else:
            raise ValueError(
                f"webcam {dev!r}: only Linux (v4l2) and macOS (avfoundation) are supported; "
                f"on Windows pass a DirectShow URL, e.g. StreamCamera('video=Name', format='dshow')"
            )
        if size is not None:
            options.setdefault("video_size", f"{int(size[0])}x{int(size[1])}")
        if fps is not None:
            options.setdefault("framerate", f"{float(fps):g}")
        kw.setdefault("name", f"webcam {dev}")
        if size is not None:
            kw["size"] = size
        if fps is not None:
            kw["fps"] = fps
        return cls(dev, format=fmt, options=options, **kw)

    # ----------------------------------------------------------------- VideoSource

    @property
    def size(self) -> tuple[int, int]:
        return self._size

    @property
    def fps(self) -> float:
        return self._fps

    def latest(self) -> Frame | None:
        with self._lock:
            return self._latest

    def start(self) -> None:
        with self._lock:
            if self._thread is not None and self._thread.is_alive() and not self._stop.is_set():
                return
            previous = self._thread
            self._stop = threading.Event()
            self._state, self._message = "connecting", f"connecting to {self.name}"
            self._last_video = time.monotonic()
            self._thread = threading.Thread(
                target=self._run, args=(self._stop, previous), name=f"StreamCamera {self.name}", daemon=True
            )
            self._thread.start()

    def stop(self) -> None:
        """Stop decoding; returns within ~1 s even while FFmpeg waits for the network."""
        with self._lock:
            thread = self._thread
            self._stop.set()
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=STOP_WAIT)

    # ----------------------------------------------------------------- status

    @property
    def running(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive() and not self._stop.is_set()

    @property
    def state(self) -> str:
        return self._state

    @property
    def message(self) -> str:
        return self._message

    @property
    def frames_decoded(self) -> int:
        return self._count

    def stats(self) -> dict[str, float | int | str]:
        """Diagnostics over the last few hundred frames: measured fps, frame age (ms, from the
        packet's arrival to the decoded RGB frame), decode + RGB conversion CPU per frame (ms),
        cumulative CPU (s), counters."""
        with self._lock:
            ages = np.array(self._ages) * 1e3
            dec = np.array(self._decode_times) * 1e3
            ft = list(self._frame_times)
        fps = (len(ft) - 1) / (ft[-1] - ft[0]) if len(ft) > 1 and ft[-1] > ft[0] else 0.0

        def pct(a, q):
            return float(np.percentile(a, q)) if a.size else float("nan")

        return {
            "state": self._state,
            "frames": self._count,
            "decode_errors": self.decode_errors,
            "reconnects": self.reconnects,
            "packets": self.packets,
            "fps": fps,
            "age_ms_median": pct(ages, 50),
            "age_ms_p99": pct(ages, 99),
            "decode_ms_median": pct(dec, 50),
            "decode_ms_p99": pct(dec, 99),
            "decode_cpu_s": self.decode_cpu_s,
            "thread_cpu_s": self.thread_cpu_s,
        }

    def _set(self, state: str, message: str, exc: BaseException | None = None) -> None:
        with self._lock:
            self._state, self._message = state, message
            if exc is not None:
                self.last_error = exc

    def _check_silence(self, since: float | None = None) -> bool:
        """``True`` (and state ``"lost"``) when no picture came for ``timeout`` (counted from
        the last picture, or from ``since`` if later: when the source was reopened)."""
        ref = self._last_video if since is None else max(self._last_video, since)
        if time.monotonic() - ref < self.timeout:
            return False
        if self._state != "lost":
            self._set("lost", f"no video from {self.name} for {self.timeout:.1f} s")
        return True

    # ----------------------------------------------------------------- the thread

    def _run(self, stop: threading.Event, previous: threading.Thread | None) -> None:
        if previous is not None:
            previous.join()  # it may still hold the UDP port
        try:
            while not stop.is_set():
                try:
                    container = av.open(
                        self.url,
                        "r",
                        format=self.format,
                        options=self.options,
                        timeout=(self._open_timeout, self._read_timeout),
                    )
                except av.error.ExitError:  # nothing arrived within the open slice / timeout
                    self._check_silence()
                    continue
                except Exception as exc:
                    if stop.is_set():
                        break
                    self._set("error", f"cannot open {self.name}: {_reason(exc)}", exc)
                    stop.wait(self.retry_interval)
                    continue
                try:
                    self._stream(container, stop)
                except Exception as exc:  # a read error (connection reset, ...): reopen
                    if not stop.is_set():
                        self._set("error", f"{self.name}: {_reason(exc)}; reconnecting", exc)
                        stop.wait(self.retry_interval)
                finally:
                    try:
                        container.close()
                    except Exception as exc:  # pragma: no cover - closing never matters
                        self.last_error = exc
                    if not stop.is_set():
                        self.reconnects += 1
        finally:
            self.thread_cpu_s = time.thread_time()

    def _stream(self, container, stop: threading.Event) -> None:
        """Demux and decode ``container`` until stop, silence, end of stream or an error."""
        if not container.streams.video:
            raise RuntimeError(f"no video stream in {self.name}")
        stream = container.streams.video[0]
        cc = stream.codec_context
        cc.thread_type = "SLICE"
        cc.thread_count = self.decoder_threads
        if self.low_delay:
            _set_low_delay(cc)
        rate = stream.average_rate
        if rate and 0 < float(rate) <= 240:
            self._fps = float(rate)
        time_base = stream.time_base
        opened = time.monotonic()
        arrivals: dict[int, float] = {}
        pace0: tuple[float, int] | None = None
        while not stop.is_set():
            try:
                for packet in container.demux(stream):
                    now = time.monotonic()
                    self.thread_cpu_s = time.thread_time()
                    if stop.is_set():
                        return
                    if packet.size:
                        self.packets += 1
                        if packet.pts is not None:
                            arrivals.setdefault(packet.pts, now)
                            while len(arrivals) > 64:
                                arrivals.pop(next(iter(arrivals)))
                    self.wait_hold(stop)  # no decoding in the study's quiet windows
                    c0 = time.thread_time()
                    try:
                        frames = packet.decode()
                    except av.error.ExitError:
                        raise
                    except (av.error.FFmpegError, ValueError) as exc:  # a corrupt or partial picture
                        self.decode_errors += 1
                        self.last_error = exc
                        frames = []
                    for vf in frames:
                        img = vf.to_ndarray(format="rgb24")
                        c1 = time.thread_time()
                        self.decode_cpu_s += c1 - c0
                        dt_cpu, c0 = c1 - c0, c1
                        t_cap = arrivals.pop(vf.pts, now) if vf.pts is not None else now
                        if self.realtime and vf.pts is not None and time_base:
                            if pace0 is None:
                                pace0 = (time.monotonic(), vf.pts)
                            due = pace0[0] + float((vf.pts - pace0[1]) * time_base)
                            if stop.wait(max(0.0, due - time.monotonic())):
                                return
                            t_cap = max(t_cap, due)
                        self._publish(img, t_cap, dt_cpu)
                    if not frames:  # parameter sets, a picture still incomplete
                        self.decode_cpu_s += time.thread_time() - c0
                    if self._check_silence(opened):  # packets, but no picture decodes
                        return
                # the demuxer ended: end of stream
                self._set("lost", f"end of stream from {self.name}; reopening")
                if not self.realtime:
                    stop.wait(self.retry_interval)
                return
            except av.error.ExitError:  # a read slice passed without a packet
                self.thread_cpu_s = time.thread_time()
                if stop.is_set() or self._check_silence(opened) or not self._packet:
                    return

    def _publish(self, img: np.ndarray, t_capture: float, cpu: float) -> None:
        with self._lock:
            frame = Frame(img, self._count, t_capture)
            self._count += 1
            self._latest = frame
            self._size = frame.size
            now = time.monotonic()
            self._last_video = now
            self._ages.append(now - t_capture)
            self._decode_times.append(cpu)
            self._frame_times.append(now)
            if self._state != "streaming":
                self._state = "streaming"
                self._message = f"streaming {self.name} ({frame.size[0]}x{frame.size[1]})"
        cb = self.on_frame
        if cb is not None:
            try:
                cb(frame)
            except Exception as exc:
                self.last_error = exc


# --------------------------------------------------------------------------- specs


def open_camera(spec: str, robot=None, **kw) -> VideoSource:
    """A video source from a spec (the ``--camera`` option).

    * ``sim``: the simulated head camera of ``robot`` (a
      :class:`~drivers.robot.sim.SimulatedRobot`, required);
    * ``go1`` or ``go1:PORT``: the Go1 head camera, RTP/H.264 on UDP 9201 (or PORT);
    * ``PATH.sdp``: an RTP stream described by that SDP file (which must exist);
    * ``/dev/videoN`` or ``N``: a webcam;
    * anything else: a URL for FFmpeg (``rtsp://``, ``http://``, ``udp://``, ``file:``) or an
      existing video file.

    ``kw`` go to the constructor (:class:`StreamCamera` or
    :class:`~drivers.video.simcam.SimulatedCamera`). Errors name the spec."""
    s = str(spec).strip()
    if not s:
        raise ValueError("empty camera spec: use 'sim', 'go1', an .sdp file, a webcam or a URL")
    low = s.lower()
    if low == "sim":
        if robot is None:
            raise ValueError("camera 'sim' needs the simulated robot (its arena and pose): pass robot=")
        from .simcam import SimulatedCamera

        return SimulatedCamera.for_robot(robot, **kw)
    if low == "go1" or low.startswith("go1:"):
        port = GO1_PORT
        if ":" in s:
            try:
                port = int(s.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"camera {spec!r}: the port after 'go1:' must be a number") from None
        try:
            return StreamCamera.go1(port, **kw)
        except ValueError as exc:
            raise ValueError(f"camera {spec!r}: {exc}") from None
    if low.endswith(".sdp") and "://" not in s:
        path = Path(s).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"camera {spec!r}: SDP file {path} does not exist")
        return StreamCamera.from_sdp(path, **kw)
    if s.startswith("/dev/video") or s.isdigit():
        try:
            return StreamCamera.webcam(s, **kw)
        except ValueError as exc:
            raise ValueError(f"camera {spec!r}: {exc}") from None
    if "://" in s or s.startswith("file:"):
        return StreamCamera(s, **kw)
    path = Path(s).expanduser()
    if path.is_file():
        return StreamCamera(str(path), **kw)
    if os.sep in s or "." in s:
        raise FileNotFoundError(f"camera {spec!r}: no such file {path}")
    raise ValueError(
        f"camera {spec!r}: not 'sim', 'go1', an .sdp file, a webcam (/dev/videoN or an index), "
        f"a URL (scheme://...) or a video file"
    )
