"""A fake Go1 head camera: a test pattern streamed as H.264 over RTP, for the camera tests and
``benchmarks/camera_decode.py`` (the receiving side is :class:`drivers.video.network.StreamCamera`).

* :func:`draw_pattern` / :func:`read_pattern`: the frame number in binary blocks that survive
  H.264, so a receiver can tell which frame it shows; :func:`pattern_colours` checks the
  channel order; :func:`camera_texture` is a background that costs an encoder about what a
  camera picture does.
* :class:`PatternSender` streams the pattern as H.264 (libx264, zerolatency, ultrafast) over RTP
  like a Go1; :func:`write_pattern_video` writes it to a video file; :func:`free_rtp_port`
  finds a port pair to send to.
* ``python -m tests.fakes.camera send --port 9201`` fakes the robot's camera by hand
  (``sdp --port 9201`` prints the SDP to receive it).
"""

from __future__ import annotations

import fractions
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np

from drivers.video.network import GO1_PORT, go1_sdp

__all__ = [
    "camera_texture",
    "draw_pattern",
    "read_pattern",
    "pattern_colours",
    "write_pattern_video",
    "free_rtp_port",
    "PatternSender",
]


def _cells(w: int, h: int) -> tuple[int, int]:
    return w // 16, max(8, h // 12)


def camera_texture(size: tuple[int, int] = (640, 480), seed: int = 0) -> np.ndarray:
    """A smooth random colour texture a little larger than ``size`` (``uint8 (h + 64, w + 64,
    3)``): a background that costs an H.264 encoder and decoder about what a camera picture
    does, once it pans and gets a little noise (:class:`PatternSender` ``texture=True``)."""
    w, h = int(size[0]) + 64, int(size[1]) + 64
    rng = np.random.default_rng(seed)

    def blur(a: np.ndarray, k: int) -> np.ndarray:  # box blur of width k along both axes
        for axis in (0, 1):
            n = a.shape[axis]
            c = np.cumsum(a, axis=axis)
            hi = np.take(c, np.clip(np.arange(n) + k // 2, None, n - 1), axis=axis)
            lo = np.take(c, np.clip(np.arange(n) - (k - k // 2), 0, None), axis=axis)
            a = (hi - lo) / k
        return a

    acc = np.zeros((h, w, 3), np.float32)
    for cell, weight in ((64, 1.0), (16, 0.4), (4, 0.15)):
        coarse = rng.uniform(-1, 1, (h // cell + 2, w // cell + 2, 3)).astype(np.float32)
        octave = np.repeat(np.repeat(coarse, cell, 0), cell, 1)[:h, :w]
        acc += weight * blur(blur(octave, cell), cell)
    acc = (acc - acc.min()) / (np.ptp(acc) + 1e-6)
    return (30 + 190 * acc).astype(np.uint8)


def draw_pattern(index: int, size: tuple[int, int] = (640, 480), background: np.ndarray | None = None) -> np.ndarray:
    """A test picture, ``uint8 (h, w, 3)`` RGB, that shows frame ``index`` (0..65535).

    Top band: 16 cells, bit ``b`` of the index (LSB first) white or black; second band: the
    complement (so a damaged picture reads as ``None``, not a wrong number). Then a red, a
    green and a blue cell (the channel order) and a white bar that moves 8 px per frame. The
    rest is dark grey, or ``background`` (``(h, w, 3)``, copied)."""
    w, h = int(size[0]), int(size[1])
    if w < 64 or h < 96:
        raise ValueError("the test pattern needs at least 64 x 96 pixels")
    cw, ch = _cells(w, h)
    img = np.full((h, w, 3), 40, np.uint8) if background is None else np.array(background[:h, :w], np.uint8)
    index = int(index) & 0xFFFF
    for b in range(16):
        bit = (index >> b) & 1
        img[:ch, b * cw : (b + 1) * cw] = 255 * bit
        img[ch : 2 * ch, b * cw : (b + 1) * cw] = 255 * (1 - bit)
    y0 = 2 * ch + ch // 2
    for k, rgb in enumerate(((255, 0, 0), (0, 255, 0), (0, 0, 255))):
        img[y0 : y0 + ch, k * cw : (k + 1) * cw] = rgb
    x = (index * 8) % (w - 16)
    img[y0 + ch + ch // 2 :, x : x + 16] = 255
    return img


def read_pattern(img: np.ndarray) -> int | None:
    """The frame number drawn by :func:`draw_pattern` into ``img``, ``None`` if unreadable."""
    h, w = img.shape[:2]
    cw, ch = _cells(w, h)
    cy0, cy1, cx0, cx1 = ch // 4, ch - ch // 4, cw // 4, cw - cw // 4
    value = 0
    for b in range(16):
        x = b * cw
        on = img[cy0:cy1, x + cx0 : x + cx1].mean() > 128
        off = img[ch + cy0 : ch + cy1, x + cx0 : x + cx1].mean() > 128
        if on == off:
            return None
        value |= int(on) << b
    return value


def pattern_colours(img: np.ndarray) -> list[tuple[int, int, int]]:
    """The mean RGB of the red, green and blue cells of :func:`draw_pattern`."""
    h, w = img.shape[:2]
    cw, ch = _cells(w, h)
    y0 = 2 * ch + ch // 2
    return [
        tuple(
            int(v)
            for v in img[y0 + ch // 4 : y0 + ch - ch // 4, k * cw + cw // 4 : (k + 1) * cw - cw // 4]
            .reshape(-1, 3)
            .mean(axis=0)
        )
        for k in range(3)
    ]


def _h264_stream(container, size: tuple[int, int], fps: float, gop: int, bit_rate: int | None = None):
    rate = fractions.Fraction(fps).limit_denominator(1001)
    s = container.add_stream("libx264", rate=rate, options={"tune": "zerolatency", "preset": "ultrafast"})
    s.width, s.height = int(size[0]), int(size[1])
    s.pix_fmt = "yuv420p"
    s.codec_context.gop_size = int(gop)
    if bit_rate:  # average bit rate instead of x264's default constant quality (crf 23)
        s.codec_context.bit_rate = int(bit_rate)
    return s


def write_pattern_video(
    path: str | os.PathLike, frames: int = 60, size: tuple[int, int] = (640, 480), fps: float = 30.0, gop: int = 15
) -> Path:
    """Write ``frames`` pattern pictures (0, 1, ...) as an H.264 video file (mp4, mkv, ...)."""
    path = Path(path)
    with av.open(str(path), "w") as out:
        s = _h264_stream(out, size, fps, gop)
        for i in range(int(frames)):
            vf = av.VideoFrame.from_ndarray(draw_pattern(i, size), format="rgb24")
            vf.pts = i
            for p in s.encode(vf):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


def free_rtp_port() -> int:
    """An even UDP port whose successor (RTCP) is free too: where a test or benchmark sends RTP."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("0.0.0.0", 0))
            port = a.getsockname()[1]
            if port % 2 or port > 65000:
                continue
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                    b.bind(("0.0.0.0", port + 1))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port pair")


class PatternSender:
    """Streams :func:`draw_pattern` frames as H.264 (libx264, zerolatency, ultrafast, GOP
    ``gop``) to ``url`` (default RTP, like a Go1's camera) at ``fps`` in its own thread.

    ``on_send(index, t)`` is called with ``time.monotonic()`` just before frame ``index`` is
    encoded. ``sent`` counts frames sent, ``last_index`` is the newest, ``bytes_sent`` the
    H.264 payload. Numbering starts at ``first_index`` so a restarted sender can continue.
    ``texture=True`` draws the pattern over a panning, slightly noisy :func:`camera_texture`
    instead of flat grey; ``bit_rate`` (bit/s) asks x264 for an average rate instead of its
    constant quality."""

    def __init__(
        self,
        url: str,
        *,
        size: tuple[int, int] = (640, 480),
        fps: float = 30.0,
        gop: int = 15,
        format: str = "rtp",
        first_index: int = 0,
        texture: bool = False,
        bit_rate: int | None = None,
        on_send: Callable[[int, float], None] | None = None,
    ):
        self.url, self.size, self.fps, self.gop, self.format = (
            url,
            (int(size[0]), int(size[1])),
            float(fps),
            gop,
            format,
        )
        self.first_index = int(first_index)
        self.texture = bool(texture)
        self.bit_rate = bit_rate
        self.on_send = on_send
        self.sent = 0
        self.bytes_sent = 0
        self.last_index: int | None = None
        self.last_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened = threading.Event()

    def start(self) -> PatternSender:
        if self._thread is None or not self._thread.is_alive():
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._run, name="PatternSender", daemon=True)
            self._thread.start()
            self._opened.wait(5.0)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _run(self) -> None:
        try:
            out = av.open(self.url, "w", format=self.format)
        except Exception as exc:
            self.last_error = exc
            self._opened.set()
            return
        try:
            s = _h264_stream(out, self.size, self.fps, self.gop, self.bit_rate)
            self._opened.set()
            period = 1.0 / self.fps
            tex = camera_texture(self.size) if self.texture else None
            rng = np.random.default_rng(1)
            w, h = self.size
            t0 = time.monotonic()
            n = 0
            while not self._stop.is_set():
                index = self.first_index + n
                bg = None
                if tex is not None:  # pan 2 px/frame along a circle-ish path, plus sensor noise
                    dx, dy = int(32 + 31 * np.sin(n / 40)), int(32 + 31 * np.cos(n / 55))
                    bg = tex[dy : dy + h, dx : dx + w] + rng.integers(0, 6, (h, w, 3), dtype=np.uint8)
                vf = av.VideoFrame.from_ndarray(draw_pattern(index, self.size, bg), format="rgb24")
                vf.pts = n
                if self.on_send is not None:
                    self.on_send(index, time.monotonic())
                for p in s.encode(vf):
                    self.bytes_sent += p.size
                    out.mux(p)
                self.sent, self.last_index = n + 1, index
                n += 1
                due = t0 + n * period
                now = time.monotonic()
                if due < now - period:  # fell behind: carry on from now rather than burst
                    t0, due = now - n * period, now
                self._stop.wait(max(0.0, due - now))
        except Exception as exc:
            self.last_error = exc
        finally:
            self._opened.set()
            try:
                out.close()
            except Exception:
                pass


def _main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m tests.fakes.camera",
        description="Fake a Go1 head camera: stream the test pattern as RTP/H.264, or print the SDP to receive one.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    snd = sub.add_parser("send", help="stream the test pattern")
    snd.add_argument("--host", default="127.0.0.1")
    snd.add_argument("--port", type=int, default=GO1_PORT)
    snd.add_argument("--size", default="640x480")
    snd.add_argument("--fps", type=float, default=30.0)
    snd.add_argument("--seconds", type=float, default=0.0, help="0: until Ctrl-C")
    sdp = sub.add_parser("sdp", help="print the SDP for a port")
    sdp.add_argument("--port", type=int, default=GO1_PORT)
    args = ap.parse_args(argv)
    if args.cmd == "sdp":
        print(go1_sdp(args.port), end="")
        return 0
    w, h = (int(v) for v in args.size.lower().split("x"))
    sender = PatternSender(f"rtp://{args.host}:{args.port}", size=(w, h), fps=args.fps).start()
    if sender.last_error is not None:
        reason = getattr(sender.last_error, "strerror", None) or sender.last_error
        print(f"cannot send to rtp://{args.host}:{args.port}: {reason}", file=sys.stderr)
        return 1
    print(f"sending {w}x{h} at {args.fps:g} fps to rtp://{args.host}:{args.port} (Ctrl-C to stop)")
    try:
        t_end = time.monotonic() + args.seconds if args.seconds > 0 else float("inf")
        while time.monotonic() < t_end and sender.last_error is None:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    sender.stop()
    return 0


if __name__ == "__main__":  # python -m tests.fakes.camera send --port 9201
    raise SystemExit(_main())
