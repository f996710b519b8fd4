"""The layout of a replay's run log: topics, JSON schemas, metadata and attachment names.

Topics (JSON messages, one JSON schema per channel, ``log_time`` in ns since the Unix epoch):

================  ===================================================================================
/dyno/setpoint    setpoints as sent: ``cycle_time_s``, ``speed_kmh``, ``speed_mps``, ``accel_mps2``,
                  ``run_mode``, ``counter``, ``scheduled_s`` / ``sent_s`` (s since the run started)
/dyno/feedback    feedback as accepted: ``speed_kmh``, ``speed_mps``, ``force_n``, ``accel_mps2``,
                  status bits, ``counter``, ``cycle_time_s`` (cycle time at reception),
                  ``target_speed_kmh`` and ``speed_error_kmh`` (measured - target)
/can/frames       every frame sent and received: ``direction``, ``id``, ``dlc``, ``data`` (base64)
/events           start, abort, watchdog, ramp-down, rejected frames: ``foxglove.Log``
/procedure/events a procedure's boundaries (only in the log of a procedure): the start and end of each
                  step (drive or soak) and of each phase of a drive, ``event``, ``step``, ``kind``,
                  ``name``, ``cycle_time_s``, ``run_mode``, durations of real and of procedure time
/dyno/band        the tolerance band at the setpoint's cycle time: ``rule``, ``target_kmh``,
                  ``upper_kmh``, ``lower_kmh`` (20 Hz, run phase; :mod:`dynotools.runs.targetview`)
/dyno/lookahead   target and band from a few seconds back to the look-ahead ahead of now, as arrays
                  against ``offset_s`` (s from now), the measured speed behind now and a cursor (5 Hz)
================  ===================================================================================

The last two are the driver's view (:data:`VIEW_TOPIC_SCHEMAS`), derived from the cycle and the others;
readers of a run need only the first five (:data:`TOPIC_SCHEMAS`); :data:`LOGGED_TOPIC_SCHEMAS` are all.

``phase`` (setpoints, feedback): the replay's phase, ``soak`` during a procedure's soak.

Metadata ``dynotools``: tool version, cycle, vehicle, options (JSON), in a procedure's log also
``procedure`` (its steps); ``dynotools.summary`` at the end of a run. Attachments: the target cycle CSV
(a procedure's drive trace) and the DBC, in a procedure's log also ``procedure.toml``.
"""

from __future__ import annotations

import base64
import json

SETPOINT_TOPIC = "/dyno/setpoint"
FEEDBACK_TOPIC = "/dyno/feedback"
FRAMES_TOPIC = "/can/frames"
EVENTS_TOPIC = "/events"
PROCEDURE_EVENTS_TOPIC = "/procedure/events"
BAND_TOPIC = "/dyno/band"
LOOK_AHEAD_TOPIC = "/dyno/lookahead"

METADATA_NAME = "dynotools"
SUMMARY_METADATA_NAME = "dynotools.summary"
CYCLE_ATTACHMENT = "target_cycle.csv"
#: the procedure file of a procedure's run (its target cycle is the procedure's drive trace)
PROCEDURE_ATTACHMENT = "procedure.toml"
DBC_ATTACHMENT = "dynotools.dbc"

DEFAULT_CHUNK_SIZE = 64 * 1024
#: chunks are closed and written at least this often: a killed run loses at most about this much
DEFAULT_FLUSH_INTERVAL_S = 0.5

# foxglove.LogLevel
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5


#: the phases of a replay, as the setpoint and feedback messages name them
REPLAY_PHASES = ["standby", "run", "ramp-down", "soak", "stop"]


def _number(description):
    return {"type": "number", "description": description}


SETPOINT_SCHEMA = {
    "title": "dynotools.Setpoint",
    "description": "A setpoint frame as sent to the dyno",
    "type": "object",
    "properties": {
        "cycle_time_s": _number("time into the driving cycle, s"),
        "speed_kmh": _number("target speed, km/h"),
        "speed_mps": _number("target speed, m/s"),
        "accel_mps2": _number("target acceleration, m/s^2"),
        "grade_pct": _number("road grade at the setpoint, % (graded cycles only)"),
        "run_mode": {"type": "integer", "description": "0 stop, 1 standby, 2 run, 3 ramp-down"},
        "run_mode_name": {"type": "string"},
        "phase": {"type": "string", "enum": REPLAY_PHASES},
        "counter": {"type": "integer", "description": "alive counter 0..15"},
        "scheduled_s": _number("scheduled send time, s since the run started"),
        "sent_s": _number("actual send time, s since the run started"),
        "lateness_ms": _number("sent_s - scheduled_s, ms"),
    },
}

FEEDBACK_SCHEMA = {
    "title": "dynotools.Feedback",
    "description": "A feedback frame from the dyno, as accepted (checksum and counter valid)",
    "type": "object",
    "properties": {
        "speed_kmh": _number("measured speed, km/h"),
        "speed_mps": _number("measured speed, m/s"),
        "force_n": _number("tractive force at the roller, N"),
        "accel_mps2": _number("measured acceleration, m/s^2"),
        "ready": {"type": "boolean"},
        "running": {"type": "boolean"},
        "fault": {"type": "boolean"},
        "speed_limited": {"type": "boolean"},
        "counter": {"type": "integer", "description": "alive counter 0..15"},
        "cycle_time_s": _number("cycle time of the replay when the frame arrived, s"),
        "target_speed_kmh": _number("target speed when the frame arrived, km/h"),
        "speed_error_kmh": _number("measured - target speed, km/h"),
        "received_s": _number("reception time, s since the run started"),
        "phase": {"type": "string", "enum": REPLAY_PHASES},
    },
}

FRAME_SCHEMA = {
    "title": "dynotools.CanFrame",
    "description": "A raw CAN frame",
    "type": "object",
    "properties": {
        "direction": {"type": "string", "enum": ["tx", "rx"]},
        "id": {"type": "integer", "description": "arbitration id"},
        "is_extended_id": {"type": "boolean"},
        "dlc": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}

LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object", "title": "time", "description": "Timestamp of log message",
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
        },
        "level": {
            "title": "foxglove.LogLevel", "description": "Log level",
            "oneOf": [{"title": "UNKNOWN", "const": 0}, {"title": "DEBUG", "const": 1},
                      {"title": "INFO", "const": 2}, {"title": "WARNING", "const": 3},
                      {"title": "ERROR", "const": 4}, {"title": "FATAL", "const": 5}],
        },
        "message": {"type": "string", "description": "Log message"},
        "name": {"type": "string", "description": "Process or node name"},
        "file": {"type": "string", "description": "Filename"},
        "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
    },
}

PROCEDURE_EVENT_SCHEMA = {
    "title": "dynotools.ProcedureEvent",
    "description": "A boundary of a test procedure: a step (drive or soak) or a phase of a drive starts or ends",
    "type": "object",
    "properties": {
        "event": {"type": "string", "enum": ["procedure_start", "step_start", "phase_start", "step_end",
                                             "procedure_end"]},
        "procedure": {"type": "string", "description": "the procedure's name"},
        "step": {"type": "integer", "description": "the step's number in the procedure, from 1"},
        "kind": {"type": "string", "enum": ["drive", "soak"]},
        "name": {"type": "string", "description": "the step's name"},
        "phase": {"type": "string", "description": "phase_start: the phase of the cycle that starts"},
        "outcome": {"type": "string", "enum": ["completed", "aborted"], "description": "step_end, procedure_end"},
        "cycle_time_s": _number("cycle time of the setpoints (the procedure's drive trace), s"),
        "run_mode": {"type": "string", "description": "soak: the run mode sent during the soak"},
        "planned_s": _number("the step's duration in the procedure, s of procedure time"),
        "elapsed_real_s": _number("step_end: how long the step took, s of real time"),
        "elapsed_s": _number("step_end: the same in procedure time (real time x speedup), s"),
        "speedup": _number("procedure seconds per real second"),
        "t_s": _number("s since the run started (real time)"),
    },
}

def _numbers(description):
    return {"type": "array", "items": {"type": "number"}, "description": description}


BAND_SCHEMA = {
    "title": "dynotools.Band",
    "description": "The speed tolerance band of the rule at the setpoint's cycle time",
    "type": "object",
    "properties": {
        "rule": {"type": "string", "enum": ["wltp", "epa"], "description": "wltp: +-2 km/h, +-1 s; epa: +-2 mph, +-1 s"},
        "cycle_time_s": _number("time into the driving cycle, s"),
        "target_kmh": _number("target speed of the cycle, km/h"),
        "upper_kmh": _number("upper limit: highest target within +-1 s + tolerance, km/h"),
        "lower_kmh": _number("lower limit: lowest target within +-1 s - tolerance, km/h"),
    },
}

LOOK_AHEAD_SCHEMA = {
    "title": "dynotools.LookAhead",
    "description": "The target and its tolerance band around now, for the driver's view",
    "type": "object",
    "properties": {
        "rule": {"type": "string", "enum": ["wltp", "epa"]},
        "cycle_time_s": _number("now: the setpoint's cycle time, s"),
        "look_back_s": _number("span behind now, s of cycle time"),
        "look_ahead_s": _number("span ahead of now, s of cycle time"),
        "time_s": _numbers("cycle times of the points, s"),
        "offset_s": _numbers("the points' cycle times - now, s"),
        "target_kmh": _numbers("target speed at the points, km/h"),
        "upper_kmh": _numbers("upper band limit at the points, km/h"),
        "lower_kmh": _numbers("lower band limit at the points, km/h"),
        "measured_offset_s": _numbers("cycle times of the measured speeds behind now - now, s"),
        "measured_kmh": _numbers("measured speed, km/h"),
        "cursor_offset_s": _numbers("the cursor at now: [0, 0], s"),
        "cursor_kmh": _numbers("the cursor's ends: [0, top of the plot], km/h"),
    },
}

TOPIC_SCHEMAS = {
    SETPOINT_TOPIC: SETPOINT_SCHEMA,
    FEEDBACK_TOPIC: FEEDBACK_SCHEMA,
    FRAMES_TOPIC: FRAME_SCHEMA,
    EVENTS_TOPIC: LOG_SCHEMA,
    PROCEDURE_EVENTS_TOPIC: PROCEDURE_EVENT_SCHEMA,
}
#: the driver's view, derived from the cycle and the setpoints (:class:`dynotools.runs.targetview.TargetView`)
VIEW_TOPIC_SCHEMAS = {
    BAND_TOPIC: BAND_SCHEMA,
    LOOK_AHEAD_TOPIC: LOOK_AHEAD_SCHEMA,
}
#: every topic a run log and the live view carry
LOGGED_TOPIC_SCHEMAS = {**TOPIC_SCHEMAS, **VIEW_TOPIC_SCHEMAS}


def frame_message(direction: str, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> dict:
    """The /can/frames message of one frame (data as base64)."""
    return {"direction": direction, "id": int(arbitration_id), "is_extended_id": bool(is_extended_id),
            "dlc": len(data), "data": base64.b64encode(bytes(data)).decode("ascii")}


def log_message(log_time_ns: int, level: int, text: str, name: str = "dynotools") -> dict:
    """A ``foxglove.Log`` message."""
    return {"timestamp": {"sec": log_time_ns // 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
            "level": int(level), "message": text, "name": name, "file": "", "line": 0}


def string_values(values: dict) -> dict:
    """Metadata values as MCAP stores them: strings as they are, anything else as JSON."""
    return {str(k): v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def decode_values(values: dict) -> dict:
    """The metadata values of :func:`string_values` with JSON decoded (strings that are not JSON kept)."""
    out = {}
    for k, v in values.items():
        try:
            out[k] = json.loads(v)
        except (TypeError, ValueError):
            out[k] = v
    return out
