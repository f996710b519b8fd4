"""Live view: stream the replay's topics to Foxglove over its WebSocket protocol (foxglove-sdk).

Open Foxglove, "Open connection", ``ws://localhost:8765``; the topics and schemas are those of the MCAP
log (:mod:`dynotools.runs.schema`), so the same layout (``recordings/foxglove-layout.json``) works live.
"""

from __future__ import annotations

import json

from ..errors import ArgumentError
from ..runs.schema import LOGGED_TOPIC_SCHEMAS

DEFAULT_LIVE_HOST = "127.0.0.1"
DEFAULT_LIVE_PORT = 8765


class LiveView:
    """A Foxglove WebSocket server with one JSON channel per replay topic.

    Use it as a sink of :class:`dynotools.runs.Recorder` (it is callable as
    ``live(topic, log_time_ns, message)``); :meth:`close` stops the server.
    """

    def __init__(self, port: int = DEFAULT_LIVE_PORT, host: str = DEFAULT_LIVE_HOST, name: str = "dynotools"):
        import foxglove

        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as err:  # port in use, bad host, ...
            text = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise ArgumentError("live_port", f"{port}: cannot start the Foxglove WebSocket server on "
                                             f"{host}: {text}") from None
        self.host = host
        self.port = self.server.port
        self.channels = {
            topic: foxglove.Channel(topic, message_encoding="json", context=self.context,
                                    schema=foxglove.Schema(name=schema["title"], encoding="jsonschema",
                                                           data=json.dumps(schema).encode()))
            for topic, schema in LOGGED_TOPIC_SCHEMAS.items()
        }

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def __call__(self, topic: str, log_time_ns: int, message: dict) -> None:
        channel = self.channels.get(topic)
        if channel is not None:
            channel.log(message, log_time=int(log_time_ns))

    def close(self) -> None:
        for channel in self.channels.values():
            channel.close()
        self.server.stop()


__all__ = ["LiveView", "DEFAULT_LIVE_PORT", "DEFAULT_LIVE_HOST"]
