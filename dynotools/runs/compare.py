"""Compare a replay's MCAP log with its target cycle: drive quality, setpoint timing, rejected frames.

The target is the cycle CSV attached to the log; the driven trace is the accepted feedback speed of
the run phase against the cycle time at which it arrived, interpolated onto the target's grid. An
aborted run is compared over the part of the cycle it reached. Drive quality (SAE J2951 ratings,
tolerance bands, achieved measures) comes from :func:`dynotools.drivequality.assess`, the same as
``dynotools simulate``.

A procedure's log (:mod:`dynotools.can.procedure`) has the procedure's drive trace as its target: it is
rated whole, and each drive on its own (:func:`procedure_steps`), each soak with its timing.
"""

from __future__ import annotations

import math
import re

import numpy as np

from ..cycle import Cycle, parse_cycle_text
from ..errors import InputError
from .reader import RunLog, read_run, require_fields
from .schema import CYCLE_ATTACHMENT, FEEDBACK_TOPIC, SETPOINT_TOPIC
from .timing import setpoint_timing

_REJECT_RE = re.compile(r"^rejected feedback frame: ([^:]+)")


def run_traces(run, target=None):
    """(target Cycle, driven Cycle or None, cycle time reached in s) of a :class:`RunLog`; ``target``: a
    Cycle to rate the run against instead of the cycle attached to the log."""
    if target is None:
        target = attached_target(run)
    require_fields(run, FEEDBACK_TOPIC)
    # the stop phase after a cycle that ended at rest belongs to the cycle's end; after a ramp-down not
    ramped = any(m.get("phase") == "ramp-down" for _, m in run.feedback)
    phases = {"run"} if ramped else {"run", "stop"}
    rows = [(m["cycle_time_s"], m["speed_mps"]) for _, m in run.feedback if m.get("phase") in phases]
    t = np.array([r[0] for r in rows], dtype=float)
    v = np.array([r[1] for r in rows], dtype=float)
    driven, reached = driven_on_target(target, t, v, f"{run.path}:/dyno/feedback")
    return target, driven, reached


def attached_target(run):
    """The target cycle a run's log carries (its cycle CSV attachment)."""
    if CYCLE_ATTACHMENT not in run.attachments:
        cut = "" if run.truncated_at_byte is None else f" (the file is cut after byte {run.truncated_at_byte})"
        raise InputError(f"{run.path}: no {CYCLE_ATTACHMENT} attachment{cut}: not a dynotools replay log")
    text = run.attachments[CYCLE_ATTACHMENT].decode("utf-8")
    name = run.info.get("cycle") or "target"
    return parse_cycle_text(text, f"{run.path}:{CYCLE_ATTACHMENT}", name=str(name))


def driven_on_target(target, cycle_time_s, speed_mps, source: str):
    """(driven Cycle or None, cycle time reached in s) of measured speeds at known cycle times.

    The samples are sorted by cycle time (several at one cycle time: their mean) and interpolated onto
    the target's grid up to the cycle time reached; the driven trace has the target's grade and phases
    over that part. None when fewer than 2 samples or 3 grid points are covered.
    """
    t, v = np.asarray(cycle_time_s, dtype=float), np.asarray(speed_mps, dtype=float)
    if t.size < 2:
        return None, 0.0
    order = np.argsort(t, kind="stable")
    t, v = t[order], v[order]
    # several frames at the same cycle time: keep their mean
    t_unique, inverse = np.unique(t, return_inverse=True)
    v_unique = np.bincount(inverse, weights=v) / np.bincount(inverse)
    reached = float(t_unique[-1])
    t_rel = target.time_s - target.t0_s
    n = int(np.count_nonzero(t_rel <= reached + 1e-9))
    if n < 3:
        return None, reached
    grid = t_rel[:n]
    driven_v = np.interp(grid, t_unique, v_unique)
    # the driven trace ran on the target's road: its grade and phases over the part reached
    driven = _first_samples(target, n).with_speed(np.maximum(driven_v, 0.0), name=f"{target.name} (measured)",
                                                  source=source)
    return driven, reached


def reached_part(target, driven):
    """The target cut to the samples ``driven`` covers (an aborted or killed run), else the target.

    The ratings resample over the target's span; beyond the driven trace's end they would hold its
    last value and rate a part of the cycle that was never driven. Grade and phases are cut with it.
    """
    return target if driven.n >= target.n else _first_samples(target, driven.n)


def _first_samples(cycle, n):
    """The first ``n`` samples of ``cycle``, with their grade and phases."""
    if n >= cycle.n:
        return cycle
    return _samples(cycle, 0, n)


def _samples(cycle, first, stop, name=None, t0_s=None):
    """Samples ``first`` up to ``stop`` (excluded) of ``cycle``, with their grade and phases."""
    return Cycle(name or cycle.name, cycle.speed_mps[first:stop], cycle.dt_s,
                 cycle.t0_s + first * cycle.dt_s if t0_s is None else t0_s, cycle.source,
                 grade_profile=None if cycle.grade_profile is None else cycle.grade_profile[first:stop],
                 phase_labels=None if cycle.phase_labels is None else cycle.phase_labels[first:stop])


def procedure_steps(run, target, driven, vehicle) -> list | None:
    """Per step of a procedure's log (its metadata ``procedure``), None for a cycle's log.

    A drive is rated on its own: its samples of the drive trace, target and driven, through
    :func:`dynotools.drivequality.assess` (J2951, bands, measures, verdict, and per phase if its cycle
    has phases); a drive the run did not reach at least 3 samples into has ``drive_quality`` None. A soak
    reports its run mode, its planned and its timed duration (``elapsed_s``, procedure time, from its
    ``step_end`` event on /procedure/events) and whether that is within its ``min_s``/``max_s``.
    ``outcome``: completed, aborted or not reached.
    """
    from ..drivequality import assess

    procedure = run.info.get("procedure")
    if not isinstance(procedure, dict):
        return None
    ends = {m.get("step"): m for _, m in run.procedure_events if m.get("event") == "step_end"}
    out = []
    for step in procedure.get("steps", []):
        end = ends.get(step.get("index"), {})
        entry = {"step": step.get("index"), "kind": step.get("kind"), "name": step.get("name"),
                 "planned_s": step.get("duration_s"), "outcome": end.get("outcome", "not reached"),
                 "elapsed_s": end.get("elapsed_s"), "elapsed_real_s": end.get("elapsed_real_s")}
        if step.get("kind") == "soak":
            lo, hi, got = step.get("min_s"), step.get("max_s"), end.get("elapsed_s")
            entry.update(run_mode=step.get("run_mode"), min_s=lo, max_s=hi,
                         within_limits=None if got is None else bool((lo is None or got >= lo - 1e-6)
                                                                      and (hi is None or got <= hi + 1e-6)))
        else:
            first, stop = int(step["first_sample"]), int(step["last_sample"]) + 1
            reached = min(stop, driven.n) if driven is not None else first
            entry.update(cycle=step.get("cycle"), phases=step.get("phases"), whole_cycle=step.get("whole_cycle"),
                         trace_start_s=step.get("trace_start_s"),
                         trace_end_s=step.get("trace_end_s"), drive_quality=None)
            if reached - first >= 3:
                part = _samples(target, first, reached, name=step.get("name"), t0_s=0.0)
                if len(part.phases) <= 1:     # one phase: the step itself, rated as a whole
                    part = Cycle(part.name, part.speed_mps, part.dt_s, 0.0, part.source, grade_profile=part.grade_profile)
                driven_part = part.with_speed(driven.speed_mps[first:reached], name=f"{part.name} (measured)",
                                              source=driven.source)
                entry["drive_quality"] = assess(part, driven_part, vehicle)
        out.append(entry)
    return out


def _procedure_lines(steps) -> list:
    """One block per step of a procedure: a soak's timing, a drive's ratings."""
    from ..drivequality import format_assessment

    lines = ["", "by step of the procedure:"]
    for st in steps:
        head = f"step {st['step']} {st['kind']} {st['name']!r}: {st['outcome']}"
        if st["kind"] == "soak":
            timed = "n/a" if st["elapsed_s"] is None else f"{st['elapsed_s']:.1f} s"
            bounds = "" if st["within_limits"] is None else (" (within its limits)" if st["within_limits"]
                                                            else " (OUTSIDE its limits)")
            lines.append(f"{head}, run mode {st['run_mode']}, {st['planned_s']:g} s planned, {timed} timed{bounds}")
            continue
        part = "" if st.get("whole_cycle") else f" phases {'+'.join(st['phases'] or [])}"
        lines.append(f"{head}, cycle {st['cycle']}{part}, {st['planned_s']:g} s")
        if st["drive_quality"] is None:
            lines.append("  drive quality: not reached far enough to compare")
        else:
            lines += ["  " + line for line in format_assessment(st["drive_quality"]).splitlines()]
    return lines


def require_topics(run) -> None:
    """A log without any setpoint or feedback message cannot be compared: one-line :class:`InputError`.

    (A run that has feedback, but none in the run phase, is compared: its drive quality is None.)
    """
    for topic, items, what in ((SETPOINT_TOPIC, run.setpoints, "setpoints sent"),
                               (FEEDBACK_TOPIC, run.feedback, "feedback from the dyno")):
        if not items:
            raise InputError(f"{run.path}: no {topic} messages in the log ({what}): nothing to compare")


def rejected_counts(run) -> dict:
    """Rejected feedback frames per reason: from the summary if the run ended cleanly, else the events."""
    summary = run.summary
    if isinstance(summary.get("feedback_rejected"), dict):
        return {str(k): int(v) for k, v in summary["feedback_rejected"].items()}
    counts = {}
    for _, event in run.events:
        match = _REJECT_RE.match(event.get("message", ""))
        if match:
            counts[match.group(1)] = counts.get(match.group(1), 0) + 1
    return counts


def frames_by_message(run, protocol) -> dict:
    """Frames of the log's ``/can/frames`` per message of ``protocol`` (``other`` for the rest)."""
    names = {(c.frame.arbitration_id, c.frame.is_extended_id): c.frame.name
             for c in [protocol.setpoint, *protocol.feedback_messages]}
    counts = {}
    for (direction, frame_id, extended), n in run.frame_ids.items():
        name = f"{direction} {names.get((frame_id, extended), 'other')}"
        counts[name] = counts.get(name, 0) + n
    return counts


def run_protocol(run, profile=None):
    """The protocol of a run: ``profile`` (a name, file or Protocol) if given, else the profile the log
    carries, else the shipped default."""
    from ..can.profile import load_profile, profile_of_log
    from ..can.protocol import Protocol

    if isinstance(profile, Protocol):
        return profile
    if profile is not None:
        return load_profile(profile)
    return profile_of_log(run.attachments) or load_profile()


def compare_run(path, vehicle=None, profile=None) -> dict:
    """The comparison report of a replay log (JSON-serialisable); ``path`` the log's path, or the
    :class:`~dynotools.runs.reader.RunLog` read from it.

    ``vehicle``: a Vehicle, name or TOML path; default the vehicle recorded in the log, else ``paper``.
    ``profile``: the protocol to name the logged frames by (default: the one the log carries).
    Keys: ``run`` (cycle, vehicle, outcome, reached), ``drive_quality`` (``assess`` report, None if the
    run reached fewer than 3 samples), ``setpoint_timing``, ``rejected`` (per reason and total),
    ``frames``, ``notes`` (what a reader should know about the log: cut short, no footer).
    """
    from ..drivequality import assess
    from ..vehicle import load_vehicle

    run = path if isinstance(path, RunLog) else read_run(path)
    path = run.path
    info, summary = run.info, run.summary
    vehicle = load_vehicle(vehicle if vehicle is not None else (info.get("vehicle") or "paper"))
    target, driven, reached = run_traces(run)
    require_topics(run)
    require_fields(run, SETPOINT_TOPIC)
    options = info.get("options") if isinstance(info.get("options"), dict) else {}
    rate_hz = float(options.get("rate_hz") or 100.0)
    scheduled = [m["scheduled_s"] for _, m in run.setpoints]
    sent = [m["sent_s"] for _, m in run.setpoints]
    timing = setpoint_timing(scheduled, sent, rate_hz,
                             int(summary.get("timing", {}).get("skipped_frames", 0) or 0))
    rejected = rejected_counts(run)
    report = assess(reached_part(target, driven), driven, vehicle) if driven is not None else None
    steps = procedure_steps(run, target, driven, vehicle)
    protocol = run_protocol(run, profile)
    aborts = [e["message"] for _, e in run.events if e.get("message", "").startswith("abort:")]
    outcome = summary.get("outcome") or ("aborted" if aborts else "incomplete (no summary in the log)")
    return {
        "log": str(path),
        "run": {
            "cycle": target.name,
            "cycle_duration_s": target.duration_s,
            "cycle_time_reached_s": reached,
            "vehicle": vehicle.name,
            "outcome": outcome,
            "reason": summary.get("reason") or (aborts[0] if aborts else None),
            "speedup": options.get("speedup"),
            "tool_version": info.get("tool_version"),
            "log_complete": run.complete,
            "truncated_at_byte": run.truncated_at_byte,
        },
        "notes": list(run.notes),
        "drive_quality": report,
        "setpoint_timing": timing,
        "rejected": {"by_reason": rejected, "total": int(sum(rejected.values()))},
        "frames": dict(run.frames),
        "protocol": {"profile": protocol.name, "dbc": protocol.dbc_path.name,
                     "frames_by_message": frames_by_message(run, protocol)},
        "events": len(run.events),
        **({"procedure": {"name": info["procedure"].get("name"), "rule": info["procedure"].get("rule"),
                          "steps": steps}} if steps is not None else {}),
    }


def _ms(value):
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.3f} ms"


def format_comparison(report: dict) -> str:
    """Human-readable text of :func:`compare_run`'s report."""
    from ..drivequality import format_assessment

    r = report["run"]
    lines = [f"run: {report['log']}",
             f"  cycle {r['cycle']} ({r['cycle_duration_s']:g} s), reached {r['cycle_time_reached_s']:.1f} s, "
             f"vehicle {r['vehicle']}, outcome: {r['outcome']}"
             + (f" ({r['reason']})" if r.get("reason") and r["outcome"] != "completed" else "")]
    lines += [f"  note: {note}" for note in report.get("notes", ())]
    if report["drive_quality"] is not None:
        lines += ["", format_assessment(report["drive_quality"])]
    else:
        lines += ["", "drive quality: not enough feedback in the run phase to compare"]
    if report.get("procedure"):
        lines += _procedure_lines(report["procedure"]["steps"])
    t = report["setpoint_timing"]
    lines += ["", f"setpoint stream: {t['frames']} frames at {1e3 / t['nominal_period_ms']:g} Hz",
              f"  period p50 {_ms(t.get('period_p50_ms'))}, p99 {_ms(t.get('period_p99_ms'))}, "
              f"max {_ms(t.get('period_max_ms'))}",
              f"  jitter p99 {_ms(t.get('jitter_p99_ms'))}, max {_ms(t.get('jitter_max_ms'))}; "
              f"late frames {t.get('late_frames', 0)}, skipped {t.get('skipped_frames', 0)}, "
              f"drift at end {_ms(t.get('drift_end_ms'))}"]
    rej = report["rejected"]
    detail = ", ".join(f"{k} {v}" for k, v in sorted(rej["by_reason"].items())) or "none"
    lines.append(f"rejected feedback frames: {rej['total']} ({detail})")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------ --target

def compare_target(target, recording_path, vehicle=None, measured_speed=None, profile=None, dbc=None,
                   columns=None) -> dict:
    """The report of :func:`compare_target_traces` alone."""
    return compare_target_traces(target, recording_path, vehicle, measured_speed, profile, dbc, columns)[0]


def compare_target_traces(target, recording_path, vehicle=None, measured_speed=None, profile=None, dbc=None,
                          columns=None) -> tuple:
    """(report, target Cycle, driven Cycle or None): rate a run recorded by any system against the cycle ``target`` (JSON-serialisable report).

    ``recording_path``: an MDF4, CAN log (BLF, ASC, TRC, candump), CSV or workbook recording
    (:mod:`dynotools.runs.foreign`), or a dynotools MCAP log (its feedback on its logged cycle time).
    ``target``: a Cycle, built-in name or cycle file. ``vehicle``: default the vehicle an MCAP log
    records, else ``paper``. ``measured_speed``, ``profile``, ``dbc``, ``columns``: how the recording
    is read (:func:`dynotools.runs.foreign.read_recording`). The drive quality is the same
    :func:`dynotools.drivequality.assess` as ``compare`` and ``simulate`` report (SAE J2951 ratings,
    WLTP and EPA bands, achieved measures), over the part of the cycle the recording reached.

    Keys: ``recording``, ``run`` (cycle, duration, cycle time reached, vehicle), ``alignment`` (how the
    recording's time was put on the cycle's: :func:`dynotools.runs.foreign.align`), ``notes``,
    ``drive_quality`` (None if fewer than 3 samples of the cycle were reached).
    """
    from ..cycle import load_cycle
    from ..drivequality import assess
    from ..vehicle import load_vehicle
    from .foreign import align, read_recording, recording_format

    target = load_cycle(target)
    notes = list(target.meta.get("notes", ()))
    if recording_format(recording_path) == "mcap":
        run = read_run(recording_path)
        require_topics(run)
        _, driven, reached = run_traces(run, target=target)
        vehicle = vehicle if vehicle is not None else (run.info.get("vehicle") or "paper")
        recording = {"path": str(recording_path), "format": "mcap", "speed": "/dyno/feedback speed_mps",
                     "samples": len(run.feedback), "cycle_time": "/dyno/feedback cycle_time_s"}
        alignment = {"method": "cycle time", "offset_s": None, "text": "on the cycle time the log carries"}
        notes += list(run.notes)
    else:
        found = read_recording(recording_path, measured_speed, profile=profile, dbc=dbc, columns=columns)
        t, v, alignment = align(found, target)
        driven, reached = driven_on_target(target, t, v, f"{recording_path}: {found.speed_source}")
        recording = found.summary()
        notes += found.notes
    vehicle = load_vehicle(vehicle if vehicle is not None else "paper")
    report = assess(reached_part(target, driven), driven, vehicle) if driven is not None else None
    return {
        "recording": recording,
        "run": {"cycle": target.name, "cycle_source": target.source, "cycle_duration_s": target.duration_s,
                "cycle_time_reached_s": min(reached, target.duration_s), "vehicle": vehicle.name},
        "alignment": alignment,
        "notes": notes,
        "drive_quality": report,
    }, target, driven


def format_target_comparison(report: dict) -> str:
    """Human-readable text of :func:`compare_target`'s report."""
    from ..drivequality import format_assessment

    rec, r = report["recording"], report["run"]
    lines = [f"recording: {rec['path']} ({rec['format']}; speed: {rec['speed']})",
             f"  cycle {r['cycle']} ({r['cycle_duration_s']:g} s), reached {r['cycle_time_reached_s']:.1f} s, "
             f"vehicle {r['vehicle']}",
             f"  aligned {report['alignment']['text']}"]
    lines += [f"  note: {note}" for note in report.get("notes", ())]
    if report["drive_quality"] is not None:
        lines += ["", format_assessment(report["drive_quality"])]
    else:
        lines += ["", "drive quality: the recording covers fewer than 3 samples of the cycle"]
    return "\n".join(lines)
