"""The driver's aid's HTTP server: the page, the run's trace once, and the live state as it changes.

Standard library only (:mod:`http.server`, one thread per connection). Routes:

==============  =========================================================================================
``/``           the page (``static/index.html``, ``app.js``, ``style.css``)
``/trace``      the target trace and band (:func:`dynotools.driveraid.trace.band_trace`) and the view's
                look-back and look-ahead, s, as JSON
``/state``      the current snapshot (:class:`dynotools.driveraid.live.DriverAidState`) as JSON
``/stream``     Server-Sent Events: one ``data:`` line of the snapshot per update (the current one on
                connecting), each with ``sent_ns``, the server's clock when it was written
==============  =========================================================================================
"""

from __future__ import annotations

import json
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from ..errors import InputError
from ..runs.targetview import DEFAULT_LOOK_AHEAD_S, DEFAULT_LOOK_BACK_S   # the page's spans are the logs'
from .live import DriverAidState
from .trace import band_trace

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
#: an idle event stream sends a comment this often, s (a closed page is noticed)
KEEPALIVE_S = 1.0

#: :meth:`DriverAidServer.end_run` lets the pages receive the ending this long before the server stops, s
END_GRACE_S = 0.3

_STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
           "/index.html": ("index.html", "text/html; charset=utf-8"),
           "/app.js": ("app.js", "text/javascript; charset=utf-8"),
           "/style.css": ("style.css", "text/css; charset=utf-8")}


def _static_file(name: str) -> bytes:
    return (resources.files("dynotools.driveraid") / "static" / name).read_bytes()


class DriverAidServer:
    """Serves the driver's aid for one run of ``cycle`` under the band ``rule`` ("wltp" or "epa").

    Use :attr:`state` (or the server itself, which forwards to it) as a recorder sink;
    :meth:`finish` marks the end of the run, :meth:`close` stops the server. ``port`` 0 picks a free one.
    """

    def __init__(self, cycle, rule: str = "wltp", port: int = DEFAULT_PORT, host: str = DEFAULT_HOST,
                 look_ahead_s: float = DEFAULT_LOOK_AHEAD_S, look_back_s: float = DEFAULT_LOOK_BACK_S,
                 source: str = "replay"):
        trace = band_trace(cycle, rule)
        self.state = DriverAidState(trace)
        self._trace_json = json.dumps({**trace, "look_ahead_s": float(look_ahead_s),
                                       "look_back_s": float(look_back_s), "source": source}).encode()
        self._files = {route: (_static_file(name), kind) for route, (name, kind) in _STATIC.items()}
        try:
            self.httpd = ThreadingHTTPServer((host, port), self._handler_class())
        except OSError as err:
            raise InputError(f"driver's aid: cannot serve on {host}:{port}: {err.strerror or err}") from None
        self.httpd.daemon_threads = True
        self.host = host
        self.port = self.httpd.server_address[1]
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.1},
                                        name="driver-aid", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def __call__(self, topic: str, log_time_ns: int, message: dict) -> None:
        self.state(topic, log_time_ns, message)

    def finish(self, outcome: str, reason: str = "") -> None:
        self.state.finish(outcome, reason)

    def end_run(self, result=None, error=None) -> None:
        """The replay is over: mark its ending (from its :class:`~dynotools.can.replay.ReplayResult`, or the
        error that ended it) on the page, then :meth:`close`."""
        if result is not None:
            self.finish(result.outcome, result.reason)
        else:
            self.finish("aborted", str(error) if error is not None else "the replay stopped with an error")
        time.sleep(END_GRACE_S)
        self.close()

    def close(self) -> None:
        """Stop the event streams (the page keeps what it last showed) and the server."""
        self.state.close()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(5.0)

    # ---------------------------------------------------------------- requests

    def _handler_class(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            disable_nagle_algorithm = True   # each event is its own small write: send it now

            def do_GET(self):
                path = self.path.split("?", 1)[0]
                if path in server._files:
                    self._reply(*server._files[path])
                elif path == "/trace":
                    self._reply(server._trace_json, "application/json")
                elif path == "/state":
                    self._reply(json.dumps(server.state.snapshot()).encode(), "application/json")
                elif path == "/stream":
                    server._stream(self)
                else:
                    self.send_error(HTTPStatus.NOT_FOUND)

            def _reply(self, body: bytes, kind: str):
                self.send_response(HTTPStatus.OK)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):   # no access log on the operator's terminal
                pass

        return Handler

    def _stream(self, handler) -> None:
        """One page's event stream, until the page goes or the server closes."""
        handler.send_response(HTTPStatus.OK)
        handler.send_header("Content-Type", "text/event-stream")
        handler.send_header("Cache-Control", "no-store")
        handler.end_headers()
        snapshot = self.state.snapshot()
        try:
            while True:
                if snapshot is None:
                    if self.state.closed:
                        return
                    handler.wfile.write(b": keepalive\n\n")
                else:
                    snapshot["sent_ns"] = time.time_ns()
                    handler.wfile.write(b"data: " + json.dumps(snapshot).encode() + b"\n\n")
                    seq = snapshot["seq"]
                snapshot = self.state.wait_newer(seq, KEEPALIVE_S)
        except (BrokenPipeError, ConnectionResetError):
            return


__all__ = ["DriverAidServer", "DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_LOOK_AHEAD_S", "DEFAULT_LOOK_BACK_S"]
