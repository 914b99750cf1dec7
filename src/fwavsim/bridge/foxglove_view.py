"""A live Foxglove view of the bridge: a Foxglove WebSocket server (``foxglove-sdk``, the
``ros`` extra) that carries the bridge's topics, the same CDR bytes as DDS and the bag,
with their ROS 2 message definitions as schemas. Open Foxglove, "Open connection",
``ws://localhost:PORT``. Clients must offer the ``foxglove.sdk.v1`` subprotocol (Foxglove
itself does)."""

from __future__ import annotations

import foxglove

from fwavsim.io.ros2.messages import Topic, typestore


class FoxgloveView:
    """A Foxglove WebSocket server on ``host:port`` with a channel per topic of
    ``topics``."""

    def __init__(self, topics: list[Topic], port: int, host: str = "127.0.0.1"):
        self.server = foxglove.start_server(name="fwavsim", host=host, port=port)
        self.port = self.server.port
        self.channels = {}
        for t in topics:
            text, _ = typestore().generate_msgdef(t.msgtype, ros_version=2)
            schema = foxglove.Schema(name=t.msgtype, encoding="ros2msg", data=text.encode())
            self.channels[t.name] = foxglove.Channel(t.name, schema=schema, message_encoding="cdr")

    def log(self, topic: str, time_ns: int, cdr: bytes) -> None:
        """Send ``cdr`` on ``topic``'s channel, logged at ``time_ns`` (its stamp)."""
        self.channels[topic].log(cdr, log_time=time_ns)

    def close(self) -> None:
        """Close every channel and stop the server."""
        for channel in self.channels.values():
            channel.close()
        self.server.stop()
