"""Benchmark: ``dynotools export`` of a 30-minute 100 Hz run to each format, beside a plain baseline.

The run log is made with the recorder itself (no 30-minute replay): the setpoints of a repeated NEDC
at 100 Hz and the feedback at 50 Hz, each with its CAN frame encoded by the shipped profile, as a replay
writes them (same topics, fields and frames). The baseline for each format does the same conversion
with the libraries alone, in the same process: the mcap package's reader and ``json`` for the log, then
python-can's writer for the frame formats, asammdf ``MDF.append``/``save`` for MF4 and ``csv`` for CSV.
For the frame formats, python-can's writer alone (fed ready-made ``can.Message`` objects, one call per
frame) is timed too: the floor of a conversion frame by frame through it (the export writes the lines of
the text formats in blocks, so it can go below it). ``export_run`` is timed in this process (python-can
and asammdf imported before, once), and ``python -m dynotools export`` in a fresh process (imports
included); CPU times next to wall times (the machine is shared: wall time also counts other processes'
turns); every figure is the median of ``--repeat`` runs.

    python bench/bench_export.py [--minutes 30] [--repeat 3] [--json] [--no-cli] [--formats .blf ...]
"""

from __future__ import annotations

import argparse
import base64
import csv
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from common import machine, machine_speed_s, today  # noqa: E402

SETPOINT_RATE_HZ = 100.0
FEEDBACK_EVERY = 2          # one feedback frame per two setpoints: 50 Hz, the profile's 20 ms


def synthetic_run(path, minutes: float = 30.0, formats=(".mcap",)) -> dict:
    """Write a run of ``minutes`` to ``path`` (and to the same stem with each of ``formats``) with the
    recorder, as fast as it writes. Returns the message counts."""
    import numpy as np

    from dynotools.can import RunMode, load_profile
    from dynotools.cycle import format_cycle_csv, load_cycle
    from dynotools.runs import CYCLE_ATTACHMENT, FEEDBACK_TOPIC, FRAMES_TOPIC, SETPOINT_TOPIC, Recorder, frame_message
    from dynotools.units import KMH_PER_MPS

    protocol = load_profile()
    cycle = load_cycle("nedc")
    n = int(minutes * 60 * SETPOINT_RATE_HZ)
    period_s = 1.0 / SETPOINT_RATE_HZ
    t_cycle = np.arange(n) * period_s % cycle.duration_s
    speed = np.interp(t_cycle, cycle.time_s, cycle.speed_mps)
    accel = np.gradient(speed, period_s)
    t0_ns = time.time_ns()
    paths = [Path(path).with_suffix(s) for s in formats]
    recorder = Recorder(paths, {"cycle": cycle.name, "options": {"rate_hz": SETPOINT_RATE_HZ}},
                        [(CYCLE_ATTACHMENT, "text/csv", format_cycle_csv(cycle).encode()), *protocol.attachments()],
                        overwrite=True)
    counts = {"setpoints": 0, "feedback": 0, "frames": 0}
    for k in range(n):
        t_ns = t0_ns + int(k * period_s * 1e9)
        v, a, ct = float(speed[k]), float(accel[k]), float(t_cycle[k])
        data = protocol.encode_setpoint(v, a, ct, RunMode.RUN, k % 16)
        recorder.put(SETPOINT_TOPIC, t_ns, {
            "cycle_time_s": ct, "speed_kmh": v * KMH_PER_MPS, "speed_mps": v, "accel_mps2": a, "run_mode": 2,
            "run_mode_name": "run", "counter": k % 16, "scheduled_s": k * period_s, "sent_s": k * period_s + 2e-6,
            "lateness_ms": 0.002, "phase": "run"})
        recorder.put(FRAMES_TOPIC, t_ns, frame_message("tx", protocol.setpoint_id, data))
        counts["setpoints"] += 1
        counts["frames"] += 1
        if k % FEEDBACK_EVERY == 1:
            t_rx = t_ns + 400_000
            measured = max(0.0, v - 0.05)
            force = 1500.0 * a + 150.0
            fb = protocol.encode_feedback(measured, force, a, (k // FEEDBACK_EVERY) % 16, running=True)
            recorder.put(FEEDBACK_TOPIC, t_rx, {
                "speed_kmh": measured * KMH_PER_MPS, "speed_mps": measured, "force_n": force, "accel_mps2": a,
                "ready": True, "running": True, "fault": False, "speed_limited": False,
                "counter": (k // FEEDBACK_EVERY) % 16, "cycle_time_s": ct, "target_speed_kmh": v * KMH_PER_MPS,
                "speed_error_kmh": (measured - v) * KMH_PER_MPS, "received_s": k * period_s + 4e-4,
                "phase": "run"})
            recorder.put(FRAMES_TOPIC, t_rx, frame_message("rx", protocol.feedback_id, fb))
            counts["feedback"] += 1
            counts["frames"] += 1
    recorder.add_summary({"outcome": "completed", "frames_sent": counts["setpoints"]})
    error = recorder.close()
    if error:
        raise RuntimeError(error)
    return counts


# ------------------------------------------------------------------------------------------ baselines

def _baseline_messages(path, topics):
    """(topic, log_time_ns, JSON dict) of ``topics`` with the mcap package's reader and json alone."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            yield channel.topic, message.log_time, json.loads(message.data)


def baseline_frames(path, out):
    """The frames of the log to ``out`` with python-can's Logger (suffix dispatch) alone."""
    import can

    with can.Logger(out) as writer:
        for _topic, t, m in _baseline_messages(path, ["/can/frames"]):
            writer.on_message_received(can.Message(timestamp=t / 1e9, arbitration_id=m["id"],
                                                   is_extended_id=m["is_extended_id"],
                                                   data=base64.b64decode(m["data"]), is_rx=m["direction"] == "rx"))


def _baseline_columns(path):
    import numpy as np

    cols = {"/dyno/setpoint": ([], {"speed_kmh": [], "accel_mps2": [], "cycle_time_s": [], "run_mode": []}),
            "/dyno/feedback": ([], {"speed_kmh": [], "force_n": [], "speed_error_kmh": []})}
    frames = []
    for topic, t, m in _baseline_messages(path, ["/dyno/setpoint", "/dyno/feedback", "/can/frames"]):
        if topic == "/can/frames":
            frames.append((t, m))
            continue
        times, fields = cols[topic]
        times.append(t)
        for name, values in fields.items():
            values.append(m.get(name, float("nan")))
    return {topic: (np.array(times), {k: np.array(v, dtype=float) for k, v in fields.items()})
            for topic, (times, fields) in cols.items()}, frames


def baseline_mf4(path, out):
    """The channels and the frames with asammdf alone (MDF.append, bus logging as CAN_DataFrame)."""
    import numpy as np
    from asammdf import MDF, Signal

    cols, frames = _baseline_columns(path)
    t0 = min(times[0] for times, _ in cols.values())
    mdf = MDF(version="4.10")
    for times, fields in cols.values():
        mdf.append([Signal(values, (times - t0) / 1e9, name=name) for name, values in fields.items()])
    dtype = np.dtype([("CAN_DataFrame.ID", "<u4"), ("CAN_DataFrame.DLC", "<u1"), ("CAN_DataFrame.DataBytes", "(8,)u1")])
    rows = np.zeros(len(frames), dtype=dtype)
    stamps = np.empty(len(frames))
    for i, (t, m) in enumerate(frames):
        data = base64.b64decode(m["data"])
        rows[i] = (m["id"], len(data), tuple(data.ljust(8, b"\0")))
        stamps[i] = (t - t0) / 1e9
    mdf.append(Signal(rows, stamps, name="CAN_DataFrame"))
    mdf.save(out, overwrite=True)
    mdf.close()


def baseline_csv(path, out):
    """The channels on the union of their times with csv alone."""
    cols, _frames = _baseline_columns(path)
    rows = []
    for topic, (times, fields) in cols.items():
        names = list(fields)
        for i, t in enumerate(times):
            rows.append((t, topic, [fields[n][i] for n in names]))
    rows.sort(key=lambda r: r[0])
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        for t, topic, values in rows:
            w.writerow([t, topic, *values])


def writer_alone(messages, out):
    """python-can's writer for ``out``'s suffix fed ready-made ``can.Message`` objects: the floor of any
    export through python-can's writers (no reading, no decoding, no building of the messages)."""
    import can

    with can.Logger(out) as writer:
        for message in messages:
            writer.on_message_received(message)


BASELINES = {".mf4": baseline_mf4, ".csv": baseline_csv}
FORMATS = (".mf4", ".blf", ".asc", ".trc", ".log", ".csv")


def median(values) -> float:
    return statistics.median(list(values))


def timed(func, *args) -> tuple:
    """(wall s, CPU s of this process) of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    func(*args)
    return time.perf_counter() - wall, time.process_time() - cpu


def timed_cli(log, out) -> tuple:
    """(wall s, CPU s of the child) of ``python -m dynotools export LOG -o OUT --overwrite`` in a fresh
    process: what a user waits for, the start of Python and the imports included (python-can imports
    asammdf, which imports sympy: about a second on this machine)."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dynotools", "export", str(log), "-o", str(out), "--overwrite"],
                   check=True, stdout=subprocess.DEVNULL, cwd=Path(__file__).resolve().parent.parent)
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--no-cli", dest="cli", action="store_false",
                        help="do not time `python -m dynotools export` in a fresh process")
    parser.add_argument("--formats", nargs="+", default=list(FORMATS), choices=FORMATS)
    args = parser.parse_args(argv)
    import importlib

    for name in ("can", "asammdf"):     # imported once here: the first timed run is not charged with it
        importlib.import_module(name)
    from dynotools.runs.columns import read_columns
    from dynotools.runs.export import export_run

    witness_before = machine_speed_s()
    with tempfile.TemporaryDirectory(prefix="bench-export-") as folder:
        log = Path(folder) / "run.mcap"
        start = time.perf_counter()
        counts = synthetic_run(log, args.minutes)
        made_s = time.perf_counter() - start
        rows = []
        for suffix in args.formats:
            out = Path(folder) / f"export{suffix}"
            base = Path(folder) / f"baseline{suffix}"
            ours = [timed(export_run, log, out, True) for _ in range(args.repeat)]
            theirs = [timed(BASELINES.get(suffix, baseline_frames), log, base) for _ in range(args.repeat)]
            alone = [(float("nan"), float("nan"))]
            if suffix not in BASELINES:     # the messages only while they are needed: a heap of 270,000
                columns, _run = read_columns(log, topics=["/can/frames"])      # objects slows the others'
                messages = list(columns.can_messages())                        # garbage collections
                del columns
                alone = [timed(writer_alone, messages, Path(folder) / f"alone{suffix}") for _ in range(args.repeat)]
                del messages
            cli = [timed_cli(log, Path(folder) / f"cli{suffix}") for _ in range(args.repeat)] if args.cli else \
                [(float("nan"), float("nan"))]
            rows.append({"writer_alone_s": median(w for w, _ in alone), "writer_alone_cpu_s": median(c for _, c in alone),
                         "cli_s": median(w for w, _ in cli), "cli_cpu_s": median(c for _, c in cli),
                         "format": suffix, "export_s": median(w for w, _ in ours), "export_cpu_s": median(c for _, c in ours),
                         "baseline_s": median(w for w, _ in theirs), "baseline_cpu_s": median(c for _, c in theirs),
                         "export_bytes": out.stat().st_size, "baseline_bytes": base.stat().st_size})
        log_bytes = log.stat().st_size
        load = os.getloadavg()[0]
    witness = (witness_before, machine_speed_s())
    report = {"date": today(), "machine": machine(), "load_average_1min": load, "minutes": args.minutes,
              "counts": counts, "log_written_s": made_s, "log_bytes": log_bytes, "rows": rows,
              "machine_speed_witness_s": witness}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{today()}  {machine()}")
    print(f"log: {args.minutes:g} min, {counts}, {log_bytes / 1e6:.1f} MB, written by the recorder in {made_s:.1f} s; "
          f"load average {load:.1f} at the end (1 min); machine speed witness (bench/common.py machine_speed_s) "
          f"{witness[0]:.3f} s before, {witness[1]:.3f} s after")
    print("| format | export wall s | export CPU s | CLI process wall / CPU s | baseline wall s | baseline CPU s "
          "| python-can writer alone wall / CPU s | export MB | baseline MB |")
    print("|---|---|---|---|---|---|---|---|---|")

    def pair(wall, cpu):
        return "-" if wall != wall else f"{wall:.2f} / {cpu:.2f}"
    for r in rows:
        print(f"| {r['format']} | {r['export_s']:.2f} | {r['export_cpu_s']:.2f} | {pair(r['cli_s'], r['cli_cpu_s'])} "
              f"| {r['baseline_s']:.2f} | {r['baseline_cpu_s']:.2f} | {pair(r['writer_alone_s'], r['writer_alone_cpu_s'])} "
              f"| {r['export_bytes'] / 1e6:.1f} | {r['baseline_bytes'] / 1e6:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
