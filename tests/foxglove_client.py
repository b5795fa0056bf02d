"""A minimal Foxglove WebSocket client for tests (loopback): subscribes to every advertised
channel and decodes the binary message frames with protobuf, from the FileDescriptorSet
each channel advertises."""

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def _decoder(channel):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


class FoxgloveClient:
    def __init__(self, port: int, timeout: float = 10.0):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=timeout,
                          max_size=None, legacy=True)
        self.channels = {}
        self.subs = {}

    def subscribe_all(self, topics, timeout: float = 10.0):
        """Wait for the advertisements of ``topics`` and subscribe to them."""
        end = time.monotonic() + timeout
        while not set(topics) <= {c["topic"] for c in self.channels.values()}:
            msg = self.ws.recv(timeout=max(end - time.monotonic(), 0.01))
            if isinstance(msg, str):
                obj = json.loads(msg)
                if obj.get("op") == "advertise":
                    for c in obj["channels"]:
                        self.channels[c["id"]] = c
        subs = []
        for i, (cid, c) in enumerate(sorted(self.channels.items())):
            if c["topic"] in topics:
                self.subs[i + 1] = (c["topic"], _decoder(c))
                subs.append({"id": i + 1, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive(self, want: dict, timeout: float = 20.0) -> dict:
        """Decoded messages per topic until every topic in ``want`` has that many."""
        got = {t: [] for t in want}
        end = time.monotonic() + timeout
        while any(len(got[t]) < n for t, n in want.items()) and time.monotonic() < end:
            try:
                msg = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(msg, bytes) and msg[0] == 0x01:
                sub, log_time = struct.unpack_from("<IQ", msg, 1)
                topic, cls = self.subs[sub]
                got.setdefault(topic, []).append((log_time, cls.FromString(msg[13:])))
        return got

    def close(self):
        self.ws.close()
