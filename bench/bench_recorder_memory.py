"""Resident-memory growth of the MCAP recorder, without a bus and without sleeping (not in CI).

A replay at 100 Hz logs per second: 100 /dyno/setpoint, 50 /dyno/feedback and 150 /can/frames
messages (one per frame sent and received), and the recorder closes a chunk every 0.5 s. This
benchmark feeds that message mix for ``--minutes`` of simulated time as fast as the machine takes it
(30 simulated minutes in well under a minute) and samples the resident set size (``/proc/self/statm``)
every simulated 10 s. A chunk is closed every simulated 0.5 s, as in a real run, so the per-chunk
bookkeeping grows at the real rate per simulated minute.

Each variant runs in a fresh interpreter, ``--repeat`` times; the median growth rate is printed:

- ``recorder``: :class:`dynotools.runs.Recorder` writing a file (thread, queue, JSON, foxglove-sdk's MCAP
  writer, which keeps each chunk's index in compact form);
- ``recorder-realtime`` (only when asked for): the recorder at the real rate (sleeping until each
  message is due) with its own 0.5 s flush, to check that the accelerated variant grows as a run does;
- ``writer``: the bare ``mcap.writer.Writer`` (the mcap package's, keeping a ``ChunkIndex`` object per
  chunk) with the same chunk size and zstd, same messages (JSON-encoded the same way), no queue and no
  thread;
- ``writer-devnull``: the same, writing to /dev/null (no file buffering, no page cache);
- ``json``: only building the message dicts and JSON-encoding them (the floor of any variant).

Figures: MiB per simulated minute (least squares after the first simulated minute), and the growth
from the end of the first simulated minute to the end, MiB. The goal is < 10 MB over 30 minutes.

    python3 bench/bench_recorder_memory.py                     # 30 simulated minutes, 3 runs each
    python3 bench/bench_recorder_memory.py --minutes 10 --repeat 1 --variants recorder writer
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine, today  # noqa: E402

RATE_HZ = 100           # setpoints per second (one tx frame each)
FEEDBACK_EVERY = 2      # one feedback (and one rx frame) every second setpoint: 50 Hz
CHUNK_EVERY_S = 0.5     # the recorder's flush interval
SAMPLE_EVERY_S = 10.0   # simulated seconds between RSS samples
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    """Resident set size of this process (second field of /proc/self/statm), bytes."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


def messages(seconds: float, t0_ns: int):
    """Yield ``(topic, log_time_ns, message)`` as the replay logs them, for ``seconds`` of a run.

    The values vary as in a run (a speed trace with accelerations, send times with jitter) so the
    JSON texts and the compressed chunks have realistic sizes.
    """
    from dynotools import runs as rec

    n = int(seconds * RATE_HZ)
    period = 1.0 / RATE_HZ
    for k in range(n):
        t = k * period
        u = t % 100.0
        v_kmh = 0.0 if u < 10 else (u - 10) * 2.5 if u < 30 else 50.0 if u < 70 else (90 - u) * 2.5 if u < 90 else 0.0
        v = v_kmh / 3.6
        a = 0.694 if 10 <= u < 30 else -0.694 if 70 <= u < 90 else 0.0
        sent = t + 1e-4 * math.sin(k * 0.37) ** 2
        t_ns = t0_ns + int(sent * 1e9)
        yield rec.SETPOINT_TOPIC, t_ns, {
            "cycle_time_s": t, "speed_kmh": v * 3.6, "speed_mps": v, "accel_mps2": a, "run_mode": 2,
            "run_mode_name": "run", "counter": k % 16, "scheduled_s": t, "sent_s": sent,
            "lateness_ms": (sent - t) * 1e3, "phase": "run"}
        yield rec.FRAMES_TOPIC, t_ns, rec.frame_message("tx", 0x100, bytes([k % 256, 1, 2, 3, 4, 5, 6, k % 16]))
        if k % FEEDBACK_EVERY == 0:
            t_rx = sent + 3e-3
            rx_ns = t0_ns + int(t_rx * 1e9)
            vm = v * (1 + 0.01 * math.sin(k * 0.011))
            data = bytes([k % 256, 9, 8, 7, 6, 5, 4, (k // 2) % 16])
            yield rec.FRAMES_TOPIC, rx_ns, rec.frame_message("rx", 0x200, data)
            yield rec.FEEDBACK_TOPIC, rx_ns, {
                "speed_kmh": vm * 3.6, "speed_mps": vm, "force_n": 400.0 + 1000 * a + 3 * math.sin(k),
                "accel_mps2": a, "ready": True, "running": True, "fault": False, "speed_limited": False,
                "counter": (k // 2) % 16, "cycle_time_s": t, "target_speed_kmh": v * 3.6,
                "speed_error_kmh": (vm - v) * 3.6, "received_s": t_rx, "phase": "run"}


# ------------------------------------------------------------------------------- one variant (child)

def _sampled(seconds, feed, tick, finish, paced=False):
    """Feed the messages; ``tick()`` every simulated 0.5 s; RSS every simulated 10 s.

    ``paced``: sleep until each message's log time (a real-time run without a bus).
    """
    t0_ns = time.time_ns()
    samples = [(0.0, rss_bytes())]
    next_chunk = CHUNK_EVERY_S
    next_sample = SAMPLE_EVERY_S
    wall0 = time.perf_counter()
    count = 0
    for topic, t_ns, message in messages(seconds, t0_ns):
        sim_s = (t_ns - t0_ns) / 1e9
        if paced:
            ahead = sim_s - (time.perf_counter() - wall0)
            if ahead > 0:
                time.sleep(ahead)
        if sim_s >= next_chunk:
            tick()
            next_chunk += CHUNK_EVERY_S
        if sim_s >= next_sample:
            samples.append((next_sample, rss_bytes()))
            next_sample += SAMPLE_EVERY_S
        feed(topic, t_ns, message)
        count += 1
    tick()
    samples.append((seconds, rss_bytes()))
    extra = finish() or {}
    return {"samples": samples, "messages": count, "wall_s": time.perf_counter() - wall0, **extra}


def run_variant(variant: str, seconds: float, trim: bool) -> dict:
    from mcap.writer import CompressionType, Writer

    from dynotools import runs as rec

    trim_fn = None
    if trim:
        import ctypes
        trim_fn = ctypes.CDLL("libc.so.6").malloc_trim

    tmp = tempfile.TemporaryDirectory()
    path = Path(tmp.name) / "run.mcap"

    if variant == "recorder-realtime":
        # the real schedule and the recorder's own 0.5 s flush on wall time: checks that the fast
        # variant above grows as a real run does
        recorder = rec.Recorder(path, {"cycle": "soak"}, [(rec.CYCLE_ATTACHMENT, "text/csv", b"t,v\n0,0\n")])

        def finish():
            recorder.close()
            return {"file_mb": path.stat().st_size / 1e6}

        return _sampled(seconds, recorder.put, lambda: trim_fn and trim_fn(0), finish, paced=True)

    if variant == "recorder":
        recorder = rec.Recorder(path, {"cycle": "soak"}, [(rec.CYCLE_ATTACHMENT, "text/csv", b"t,v\n0,0\n")],
                                flush_interval_s=1e9)   # chunks closed by tick(), on simulated time

        def tick():
            # one chunk per simulated 0.5 s, on the writer thread in order with the messages; then wait
            # for the queue to drain (a real run never lets the queue build up either)
            recorder.flush()
            while recorder._queue.qsize():
                time.sleep(0.001)
            if trim_fn:
                trim_fn(0)

        def finish():
            recorder.close()
            return {"file_mb": path.stat().st_size / 1e6}

        return _sampled(seconds, recorder.put, tick, finish)

    if variant in ("writer", "writer-devnull"):
        stream = open(path if variant == "writer" else os.devnull, "wb")
        writer = Writer(stream, chunk_size=rec.DEFAULT_CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library="bench")
        channels = {}
        for topic, schema in rec.TOPIC_SCHEMAS.items():
            sid = writer.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        sequence = dict.fromkeys(channels, 0)

        def feed(topic, t_ns, message):
            data = json.dumps(message, separators=(",", ":")).encode()
            seq = sequence[topic]
            sequence[topic] = seq + 1
            writer.add_message(channel_id=channels[topic], log_time=t_ns, publish_time=t_ns, data=data, sequence=seq)

        def tick():
            writer.flush()
            if trim_fn:
                trim_fn(0)

        def finish():
            writer.finish()
            stream.close()
            return {"file_mb": path.stat().st_size / 1e6 if variant == "writer" else float("nan")}

        return _sampled(seconds, feed, tick, finish)

    if variant == "json":
        sink = []

        def feed(topic, t_ns, message):
            sink.append(json.dumps(message, separators=(",", ":")).encode())

        def tick():
            sink.clear()
            if trim_fn:
                trim_fn(0)

        return _sampled(seconds, feed, tick, lambda: {"file_mb": float("nan")})

    raise SystemExit(f"unknown variant {variant!r}")


# ------------------------------------------------------------------------------- figures (parent)

def slope_mib_per_min(samples, warmup_s=60.0) -> float:
    """Least-squares growth of the RSS after ``warmup_s`` simulated seconds, MiB per simulated minute."""
    pts = [(t / 60.0, b / 2**20) for t, b in samples if t >= warmup_s]
    n = len(pts)
    mt = sum(t for t, _ in pts) / n
    mb = sum(b for _, b in pts) / n
    return sum((t - mt) * (b - mb) for t, b in pts) / sum((t - mt) ** 2 for t, _ in pts)


def growth_mib(samples, warmup_s=60.0) -> tuple[float, float, float]:
    after = [b for t, b in samples if t >= warmup_s]
    return after[0] / 2**20, after[-1] / 2**20, (after[-1] - after[0]) / 2**20


def child(variant, minutes, trim, env_extra):
    env = dict(os.environ, **env_extra)
    cmd = [sys.executable, __file__, "--child", variant, "--minutes", str(minutes)] + (["--trim"] if trim else [])
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out.splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="simulated run time, min")
    parser.add_argument("--repeat", type=int, default=3, help="runs per variant (fresh interpreter each)")
    parser.add_argument("--variants", nargs="+", default=["recorder", "writer", "writer-devnull", "json"])
    parser.add_argument("--malloc-arena-max", type=int, default=None,
                        help="run the children with MALLOC_ARENA_MAX set to this")
    parser.add_argument("--trim", action="store_true", help="call glibc malloc_trim(0) after every chunk")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child:
        result = run_variant(args.child, args.minutes * 60.0, args.trim)
        print(json.dumps(result))
        return

    env_extra = {} if args.malloc_arena_max is None else {"MALLOC_ARENA_MAX": str(args.malloc_arena_max)}
    print(f"{today()}, {machine()}; {args.minutes:g} simulated min at {RATE_HZ} Hz setpoints + "
          f"{RATE_HZ // FEEDBACK_EVERY} Hz feedback, a chunk every {CHUNK_EVERY_S} s"
          + (f", MALLOC_ARENA_MAX={args.malloc_arena_max}" if env_extra else "")
          + (", malloc_trim after each chunk" if args.trim else ""))
    print()
    print("| variant | runs | messages | wall time | RSS after 1 min -> end | growth | rate (median, runs) | "
          "per 30 min | log |")
    print("|---|---|---|---|---|---|---|---|---|")
    for variant in args.variants:
        runs = [child(variant, args.minutes, args.trim, env_extra) for _ in range(args.repeat)]
        rates = [slope_mib_per_min(r["samples"]) for r in runs]
        growths = [growth_mib(r["samples"]) for r in runs]
        med = statistics.median(rates)
        mid = sorted(range(len(runs)), key=lambda i: rates[i])[len(runs) // 2]
        rss0, rss1, grown = growths[mid]
        print(f"| {variant} | {len(runs)} | {runs[mid]['messages']} | {statistics.median(r['wall_s'] for r in runs):.1f} s | "
              f"{rss0:.1f} -> {rss1:.1f} MiB | {grown:+.2f} MiB | {med:+.3f} MiB/min "
              f"({', '.join(f'{r:+.3f}' for r in rates)}) | {med * 30:+.2f} MiB | {runs[mid]['file_mb']:.1f} MB |",
              flush=True)


if __name__ == "__main__":
    main()
