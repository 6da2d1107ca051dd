"""Decoding the robot camera: H.264 over RTP on loopback into StreamCamera, as the app receives it.

Targets (issue): decode under 30 % of one core, frame age under 50 ms on loopback. A separate
process (so its encoding CPU is not counted) streams 640 x 480 H.264 at 30 fps over RTP, like
the Go1's camera: libx264 zerolatency/ultrafast, GOP 15, the frame number drawn into the
picture over a panning, slightly noisy texture (a camera-like bit rate; ``--flat`` for a flat
grey background). It writes each frame's encode-start time (``time.monotonic()``, one clock for
all processes on Linux) into a shared array keyed by frame number. The receiver is a
StreamCamera on a generated SDP; a callback in its decoding thread reads the frame number back
from each picture as soon as it is available.

Printed:

* decoded fps, frames lost (numbers never seen) and unreadable;
* CPU as % of one core: decode + RGB conversion (``time.thread_time()`` around the decode
  and ``to_ndarray`` calls in the decoding thread: the figure for the target), the whole
  decoding thread (plus demuxing, the callback), and the whole receiving process
  (``time.process_time()``: all its threads, the main one sleeping);
* frame age: the packet's demux to the decoded RGB frame (``Frame.age()`` when available),
  median / p99;
* end-to-end: the sender's encode start to the decoded frame in the receiver, median / p99.
  It includes encoding, RTP over loopback and FFmpeg's H.264 parser holding each picture
  until the next one starts (one frame period, 33 ms at 30 fps; not part of the frame age).

    python benchmarks/camera_decode.py [--seconds 20] [--size 640x480] [--fps 30] [--mbit 3] [--flat] [--json FILE]

Measured on this machine (a noisy, shared 2-core VM, load ~1.5 from other work; PyAV 18.1.1,
libavcodec 62), one decoder thread, ``--seconds 20``, textured at 3.2 Mbit/s:

    decoded 29.9 fps (599 frames; 0 lost, 0 unreadable, 0 decode errors in all)
    CPU % of one core: decode + RGB 2.7 %, decoding thread 4.5 %, receiving process 4.8 %
    frame age (demux -> RGB frame): median 1.0 ms, p99 6.6 ms
    end to end (encode start -> RGB frame): median 37.8 ms, p99 54.1 ms

``--flat`` (0.2 Mbit/s): decode + RGB 1.3 %, frame age median 0.6 / p99 3.4 ms, end to end
median 36.5 / p99 41.5 ms. ``--mbit 8``: decode + RGB 3.9 %. Both targets are met by far. The
end-to-end figure is one frame period more than encode + decode: at ``--fps 10`` it is
median 106 ms with a frame age of 1.6 ms. That is FFmpeg's H.264 parser holding each picture
until the next one begins (see ``drivers/video/network.py``); only a depacketizer that ends
pictures at the RTP marker bit would remove it.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import time
from pathlib import Path

import _common
import numpy as np

from drivers.video.network import StreamCamera, write_sdp
from tests.fakes.camera import PatternSender, free_rtp_port, read_pattern

ROOT = _common.REPO  # importing _common put the checkout on sys.path (for drivers and tests.fakes)


def send(port, size, fps, texture, bit_rate, times, totals, ready, done) -> None:
    """The sender process: stream until ``done``; encode-start times into ``times``."""
    n_max = len(times)

    def on_send(i, t):
        if i < n_max:
            times[i] = t

    sender = PatternSender(
        f"rtp://127.0.0.1:{port}", size=size, fps=fps, texture=texture, bit_rate=bit_rate, on_send=on_send
    )
    sender.start()
    ready.set()
    done.wait()
    sender.stop()
    totals[0], totals[1] = sender.sent, sender.bytes_sent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--flat", action="store_true", help="flat grey background (a trivially cheap stream)")
    ap.add_argument("--mbit", type=float, default=3.0, help="sender bit rate (Mbit/s); 0: x264's crf 23")
    ap.add_argument("--threads", type=int, default=1, help="decoder (slice) threads")
    _common.add_json_option(ap)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.lower().split("x"))
    warmup = 2.0

    ctx = mp.get_context("spawn")
    times = ctx.Array("d", int((args.seconds + warmup + 10) * args.fps), lock=False)
    totals = ctx.Array("d", 2, lock=False)
    ready, done = ctx.Event(), ctx.Event()
    port = free_rtp_port()

    records: list[tuple[float, float, int | None]] = []

    def on_frame(frame):
        records.append((time.monotonic(), frame.t_capture, read_pattern(frame.image)))

    tmp = tempfile.TemporaryDirectory()
    sdp = write_sdp(Path(tmp.name) / "camera.sdp", port)  # what StreamCamera.go1 generates, for this port
    cam = StreamCamera.from_sdp(sdp, size=size, fps=args.fps, decoder_threads=args.threads, on_frame=on_frame)
    cam.start()
    bit_rate = int(args.mbit * 1e6) if args.mbit > 0 else None
    proc = ctx.Process(
        target=send, args=(port, size, args.fps, not args.flat, bit_rate, times, totals, ready, done), daemon=True
    )
    proc.start()
    try:
        if not ready.wait(30):
            raise SystemExit("the sender process did not start")
        t_end = time.monotonic() + 15
        while cam.state != "streaming":
            if time.monotonic() > t_end:
                raise SystemExit(f"no video: {cam.message}")
            time.sleep(0.05)
        time.sleep(warmup)
        # the measuring window
        records.clear()
        w0, p0, d0, th0 = time.monotonic(), time.process_time(), cam.decode_cpu_s, cam.thread_cpu_s
        time.sleep(args.seconds)
        w1, p1, d1, th1 = time.monotonic(), time.process_time(), cam.decode_cpu_s, cam.thread_cpu_s
        rec = list(records)
    finally:
        done.set()
        proc.join(10)
        cam.stop()
        tmp.cleanup()

    wall = w1 - w0
    numbers = [n for _, _, n in rec if n is not None]
    unreadable = len(rec) - len(numbers)
    lost = (max(numbers) - min(numbers) + 1 - len(set(numbers))) if numbers else 0
    age = np.array([t - tc for t, tc, _ in rec]) * 1e3
    e2e = np.array([t - times[n] for t, _, n in rec if n is not None and n < len(times) and times[n] > 0]) * 1e3
    mbit = totals[1] * 8 / 1e6 / max(totals[0] / args.fps, 1e-9)

    print(
        f"stream: {size[0]}x{size[1]} H.264 at {args.fps:g} fps over RTP on loopback, "
        f"{'flat' if args.flat else 'textured'} ({mbit:.1f} Mbit/s), {args.threads} decoder thread(s), "
        f"{wall:.1f} s measured"
    )
    print(
        f"decoded {len(rec) / wall:.1f} fps ({len(rec)} frames; {lost} lost, {unreadable} unreadable, "
        f"{cam.decode_errors} decode errors in all)"
    )
    print(
        f"CPU % of one core: decode + RGB {100 * (d1 - d0) / wall:.1f} %, decoding thread "
        f"{100 * (th1 - th0) / wall:.1f} %, receiving process {100 * (p1 - p0) / wall:.1f} %  (target: decode < 30 %)"
    )
    if age.size:
        print(
            f"frame age (demux -> RGB frame): median {np.median(age):.1f} ms, p99 {np.percentile(age, 99):.1f} ms"
            f"  (target < 50 ms)"
        )
    if e2e.size:
        print(
            f"end to end (encode start -> RGB frame): median {np.median(e2e):.1f} ms, "
            f"p99 {np.percentile(e2e, 99):.1f} ms"
        )
    _common.write_json(
        args.json,
        {
            "size": list(size),
            "fps_sent": args.fps,
            "textured": not args.flat,
            "mbit_s": mbit,
            "decoder_threads": args.threads,
            "seconds": wall,
            "decoded_fps": len(rec) / wall,
            "frames": len(rec),
            "lost": lost,
            "unreadable": unreadable,
            "decode_errors": cam.decode_errors,
            "cpu_percent": {
                "decode_rgb": 100 * (d1 - d0) / wall,
                "decoding_thread": 100 * (th1 - th0) / wall,
                "receiving_process": 100 * (p1 - p0) / wall,
            },
            "frame_age": _common.distribution_ms(age),
            "end_to_end": _common.distribution_ms(e2e),
            "load_average": _common.load_average(),
        },
    )


if __name__ == "__main__":
    main()
