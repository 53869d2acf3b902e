#!/usr/bin/env python3
"""An OpenIGTLink test peer built on pyigtl, run by the marus-drivers tests.

    igtl_pyigtl_peer.py echo-server PORT     pyigtl server; echo every message back until STRING "quit"
    igtl_pyigtl_peer.py echo-client PORT     pyigtl client of 127.0.0.1:PORT; same echo loop
    igtl_pyigtl_peer.py watch-client PORT N  pyigtl client; print the first N messages, no echo

Every received message is printed as one JSON line (what pyigtl decoded) with "crc_ok": pyigtl itself
does not check CRCs, so the raw bytes it reads are captured and the header's CRC is compared with
pyigtl's own CRC64 of the body. Echoes are re-created from the decoded fields and packed by pyigtl, with
the same header version, message id and metadata.
"""

import json
import struct
import sys
import threading
import time

import numpy as np
import pyigtl
from pyigtl.comm import OpenIGTLinkBase
from pyigtl.messages import CRC64


class TeeSocket:
    """Records every byte pyigtl reads from the socket."""

    def __init__(self, sock):
        self.sock = sock
        self.data = bytearray()

    def recv(self, n):
        chunk = self.sock.recv(n)
        self.data += chunk
        return chunk

    def __getattr__(self, name):
        return getattr(self.sock, name)


RECEIVED = []
RECEIVED_LOCK = threading.Lock()


class CrcChecking:
    """Mixin: receive with pyigtl, check the CRC of what it read, keep every message in order."""

    def _receive_message_from_socket(self, sock):
        tee = TeeSocket(sock)
        got = OpenIGTLinkBase._receive_message_from_socket(self, tee)
        raw = bytes(tee.data)
        if len(raw) < 58:
            return got
        (body_size,) = struct.unpack(">Q", raw[42:50])
        (crc,) = struct.unpack(">Q", raw[50:58])
        body = raw[58:58 + body_size]
        crc_ok = CRC64(body) == crc
        type_name = raw[2:14].rstrip(b"\0").decode()
        device = raw[14:34].rstrip(b"\0").decode()
        message = None
        if got:
            with self.lock_incoming_messages:
                message = self.incoming_messages.pop(device, None)
        with RECEIVED_LOCK:
            RECEIVED.append((type_name, device, crc_ok, message))
        return got


class Server(CrcChecking, pyigtl.OpenIGTLinkServer):
    pass


class Client(CrcChecking, pyigtl.OpenIGTLinkClient):
    pass


def describe(type_name, device, crc_ok, m):
    d = {"event": "received", "type": type_name, "device": device, "crc_ok": crc_ok}
    if m is None:
        d["supported"] = False
        return d
    d.update(header_version=m.header_version, message_id=m.message_id, timestamp=m.timestamp,
             metadata=m.metadata)
    if isinstance(m, pyigtl.ImageMessage):
        img = np.asarray(m.image)
        shape = list(img.shape)
        d.update(shape=shape, dtype=img.dtype.str, coordinate=m.world_coordinate_system,
                 ijk_to_world=np.asarray(m.ijk_to_world_matrix, dtype=float).tolist(),
                 pixels_crc64="%016x" % CRC64(img.tobytes()))
    elif isinstance(m, pyigtl.TransformMessage):
        d["matrix"] = np.asarray(m.matrix, dtype=float).tolist()
    elif isinstance(m, pyigtl.StringMessage):
        d["text"] = m.string
    return d


def echo_of(m):
    if isinstance(m, pyigtl.ImageMessage):
        # pyigtl decodes big-endian pixels but packs only native byte order: convert (values kept).
        image = np.asarray(m.image)
        image = image.astype(image.dtype.newbyteorder("="))
        e = pyigtl.ImageMessage(image, ijk_to_world_matrix=m.ijk_to_world_matrix,
                                world_coordinate_system=m.world_coordinate_system,
                                timestamp=m.timestamp, device_name=m.device_name)
    elif isinstance(m, pyigtl.TransformMessage):
        e = pyigtl.TransformMessage(m.matrix, timestamp=m.timestamp, device_name=m.device_name)
    elif isinstance(m, pyigtl.StringMessage):
        e = pyigtl.StringMessage(m.string, timestamp=m.timestamp, device_name=m.device_name)
    else:
        return None
    e.header_version = m.header_version
    e.message_id = m.message_id
    e.metadata = dict(m.metadata)
    return e


def emit(obj):
    print(json.dumps(obj), flush=True)


def run(peer, echo, limit):
    seen = 0
    while limit is None or seen < limit:
        with RECEIVED_LOCK:
            batch = list(RECEIVED)
            RECEIVED.clear()
        if not batch:
            time.sleep(0.002)
            continue
        for type_name, device, crc_ok, m in batch:
            seen += 1
            emit(describe(type_name, device, crc_ok, m))
            if isinstance(m, pyigtl.StringMessage) and m.string == "quit":
                return
            if echo and m is not None:
                e = echo_of(m)
                if e is not None:
                    peer.send_message(e, wait=True)


def main():
    mode, port = sys.argv[1], int(sys.argv[2])
    if mode == "echo-server":
        peer = Server(port=port, local_server=True)
        emit({"event": "listening", "port": port})
        run(peer, True, None)
    elif mode in ("echo-client", "watch-client"):
        peer = Client(host="127.0.0.1", port=port)
        emit({"event": "started"})
        run(peer, mode == "echo-client", int(sys.argv[3]) if mode == "watch-client" else None)
    else:
        sys.exit("unknown mode " + mode)
    time.sleep(0.2)
    emit({"event": "done"})


if __name__ == "__main__":
    main()
