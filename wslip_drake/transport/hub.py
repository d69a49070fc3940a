"""A loopback LCM hub: the server of LCM's ``tcpq://`` provider.

With ``tcpq://127.0.0.1:PORT`` every LCM client (Drake's ``DrakeLcm``
included) keeps one TCP connection to this hub, which relays each published
message to the clients subscribed to its channel. Nothing is multicast and,
bound to 127.0.0.1, nothing leaves the machine.

The protocol (LCM's ``lcm_tcpq.c``), big-endian uint32 words: the client
sends MAGIC_CLIENT and its version, the hub answers MAGIC_SERVER and its
version; then the client sends SUBSCRIBE or UNSUBSCRIBE (channel regex) and
PUBLISH (channel, payload) frames, and the hub sends PUBLISH frames back.

    python -m wslip_drake.transport.hub --port 7700
"""

import argparse
import re
import selectors
import socket
import struct
import sys

MAGIC_SERVER = 0x287617FA
MAGIC_CLIENT = 0x287617FB
PROTOCOL_VERSION = 0x0100
PUBLISH, SUBSCRIBE, UNSUBSCRIBE = 1, 2, 3
#: The longest channel name and payload a frame may carry [bytes].
MAX_CHANNEL, MAX_PAYLOAD = 1 << 10, 1 << 24


class _Client:
    """One connection: its unparsed input and its subscriptions."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.buffer = bytearray()
        self.greeted = False
        self.patterns: dict[str, re.Pattern] = {}

    def wants(self, channel: str) -> bool:
        return any(p.fullmatch(channel) for p in self.patterns.values())


def _frames(client: _Client):
    """Complete frames at the head of ``client.buffer``, consumed: (type, channel, payload)."""
    b = client.buffer
    while True:
        if len(b) < 8:
            return
        kind, n = struct.unpack_from(">II", b, 0)
        if n > MAX_CHANNEL:
            raise ValueError(f"channel name of {n} bytes")
        end = 8 + n
        payload = b""
        if kind == PUBLISH:
            if len(b) < end + 4:
                return
            (m,) = struct.unpack_from(">I", b, end)
            if m > MAX_PAYLOAD:
                raise ValueError(f"payload of {m} bytes")
            if len(b) < end + 4 + m:
                return
            payload = bytes(b[end + 4:end + 4 + m])
            end += 4 + m
        elif len(b) < end:
            return
        channel = bytes(b[8:8 + n]).decode("utf-8", "replace")
        del b[:end]
        yield kind, channel, payload


def publish_frame(channel: str, payload: bytes) -> bytes:
    """The PUBLISH frame of ``payload`` on ``channel``."""
    name = channel.encode()
    return struct.pack(">II", PUBLISH, len(name)) + name + struct.pack(">I", len(payload)) + payload


def serve(port: int, host: str = "127.0.0.1", *, ready=None) -> None:
    """Relay LCM messages between the clients of ``host:port`` until killed.
    ``ready``: called with the bound port once the hub listens (0 picks one)."""
    listener = socket.create_server((host, port))
    listener.setblocking(False)
    selector = selectors.DefaultSelector()
    selector.register(listener, selectors.EVENT_READ, None)
    clients: dict[socket.socket, _Client] = {}
    if ready is not None:
        ready(listener.getsockname()[1])

    def drop(client: _Client) -> None:
        selector.unregister(client.sock)
        clients.pop(client.sock, None)
        client.sock.close()

    while True:
        for key, _ in selector.select():
            if key.data is None:
                sock, _ = listener.accept()
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setblocking(True)
                client = clients[sock] = _Client(sock)
                selector.register(sock, selectors.EVENT_READ, client)
                continue
            client = key.data
            try:
                data = client.sock.recv(1 << 16)
                # Acknowledge at once: the clients' small writes wait for it (Nagle).
                client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
            except OSError:
                data = b""
            if not data:
                drop(client)
                continue
            client.buffer += data
            try:
                if not client.greeted:
                    if len(client.buffer) < 8:
                        continue
                    magic, _ = struct.unpack_from(">II", client.buffer, 0)
                    if magic != MAGIC_CLIENT:
                        raise ValueError("not an LCM tcpq client")
                    del client.buffer[:8]
                    client.greeted = True
                    client.sock.sendall(struct.pack(">II", MAGIC_SERVER, PROTOCOL_VERSION))
                for kind, channel, payload in list(_frames(client)):
                    if kind == SUBSCRIBE:
                        client.patterns[channel] = re.compile(channel)
                    elif kind == UNSUBSCRIBE:
                        client.patterns.pop(channel, None)
                    elif kind == PUBLISH:
                        frame = publish_frame(channel, payload)
                        for other in list(clients.values()):
                            if other.greeted and other.wants(channel):
                                try:
                                    other.sock.sendall(frame)
                                except OSError:
                                    drop(other)
                    else:
                        raise ValueError(f"frame type {kind}")
            except (ValueError, re.error, OSError):
                drop(client)  # not a well-formed client: close it, serve the rest


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=7700, help="TCP port on 127.0.0.1")
    args = parser.parse_args(argv)
    try:
        serve(args.port, ready=lambda port: print(f"lcm hub on tcpq://127.0.0.1:{port}",
                                                   flush=True))
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
