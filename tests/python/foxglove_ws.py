"""A Foxglove WebSocket client written from the published protocol (foxglove/ws-protocol,
subprotocol `foxglove.sdk.v1`), not from minenav's code: the tests' independent peer.

It takes the server's `advertise`, subscribes to every channel, and decodes each message against
the schema that channel advertised: protobuf through the advertised FileDescriptorSet (base64),
JSON validated against the advertised JSON schema."""

import base64
import json
import struct
import time

import jsonschema
import websockets.exceptions
import websockets.sync.client as ws_client
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.unknown_fields import UnknownFieldSet

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01


class Decoder:
    """One channel's schema, ready to decode its messages. `schema`: the schema's bytes (an
    MCAP schema record's data; over WebSocket, protobuf schemas come base64-encoded)."""

    def __init__(self, topic, encoding, schema_name, schema_encoding, schema):
        self.topic = topic
        self.encoding = encoding
        channel = {"schemaEncoding": schema_encoding, "schemaName": schema_name, "topic": topic}
        if self.encoding == "protobuf":
            assert channel["schemaEncoding"] == "protobuf", channel
            fds = descriptor_pb2.FileDescriptorSet.FromString(schema)
            pool = descriptor_pool.DescriptorPool()
            pending = list(fds.file)
            # Files in any order: add each once the files it imports are in.
            while pending:
                progressed = False
                for fd in list(pending):
                    try:
                        pool.Add(fd)
                    except TypeError:
                        continue
                    pending.remove(fd)
                    progressed = True
                assert progressed, f"{self.topic}: unresolvable FileDescriptorSet"
            desc = pool.FindMessageTypeByName(channel["schemaName"])
            self.cls = message_factory.GetMessageClass(desc)
        elif self.encoding == "json":
            assert channel["schemaEncoding"] == "jsonschema", channel
            self.schema = json.loads(schema)
            jsonschema.Draft202012Validator.check_schema(self.schema)
        else:
            raise AssertionError(f"{self.topic}: unexpected encoding {self.encoding}")

    def decode(self, payload):
        if self.encoding == "protobuf":
            msg = self.cls()
            msg.ParseFromString(payload)
            # Everything the bytes held is a field of the schema (nothing unknown).
            assert len(UnknownFieldSet(msg)) == 0, f"{self.topic}: fields outside the schema"
            return msg
        value = json.loads(payload)
        jsonschema.validate(value, self.schema)
        return value


class Client:
    """Connects, reads serverInfo and the advertisements, subscribes to every channel."""

    def __init__(self, url, open_timeout=10.0):
        # No keepalive pings of our own: a deliberately slow reader would time itself out.
        self.ws = ws_client.connect(
            url, subprotocols=[SUBPROTOCOL], open_timeout=open_timeout, max_size=None, ping_interval=None
        )
        assert self.ws.subprotocol == SUBPROTOCOL
        self.channels = {}
        self.decoders = {}
        self.subscriptions = {}
        self.server_info = None

    def read_advertisements(self, topics, timeout=10.0):
        """Reads text messages until every topic in `topics` is advertised."""
        deadline = time.monotonic() + timeout
        while not topics <= {c["topic"] for c in self.channels.values()}:
            left = deadline - time.monotonic()
            assert left > 0, f"not advertised: {topics - {c['topic'] for c in self.channels.values()}}"
            self._handle(self.ws.recv(timeout=left))

    def subscribe_all(self):
        subs = []
        for n, (cid, ch) in enumerate(sorted(self.channels.items()), start=1):
            self.subscriptions[n] = cid
            schema = ch["schema"]
            schema = base64.b64decode(schema) if ch["encoding"] == "protobuf" else schema.encode()
            self.decoders[cid] = Decoder(ch["topic"], ch["encoding"], ch["schemaName"], ch["schemaEncoding"], schema)
            subs.append({"id": n, "channelId": cid})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _handle(self, frame):
        """A text frame updates the channel table; a binary one is returned decoded."""
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            elif msg["op"] == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            return None
        if frame[0] != OP_MESSAGE_DATA:
            return None
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        cid = self.subscriptions[sub_id]
        return self.channels[cid]["topic"], log_time, self.decoders[cid].decode(frame[13:])

    def messages(self, timeout=30.0):
        """Yields (topic, log_time_ns, decoded) until the server closes the connection."""
        while True:
            try:
                frame = self.ws.recv(timeout=timeout)
            except websockets.exceptions.ConnectionClosed:
                return
            m = self._handle(frame)
            if m is not None:
                yield m

    def close(self):
        self.ws.close()

