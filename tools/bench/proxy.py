"""A TCP fault proxy on loopback: a host's uplink goes through it, and a test or a bench
makes the link slow, narrow, stalled or reset (test tooling; threads, no dependency).

    proxy = FaultProxy(("127.0.0.1", router_port)).start()   # listens on proxy.port
    proxy.latency_s = 0.05        # each chunk delivered 50 ms after it was read
    proxy.rate_bps = 200_000      # a bandwidth cap, bytes per second and direction
    proxy.stall(3.0)              # a blackhole: nothing crosses for 3 s, then all of it
    proxy.stall(None)             # ... for ever (until ``resume()``)
    proxy.reset()                 # every connection closed with a TCP RST
    proxy.close()

A stall holds what was sent, as TCP would over a link that drops every packet (the
sender retransmits): if the link outlives it, all of it arrives afterwards. New
connections made during a stall are held too. ``bytes_seen`` keeps every byte that
crossed (``record=True``), to check that nothing crosses in plaintext.
"""

from __future__ import annotations

import collections
import socket
import struct
import threading
import time

from setfleet.protocol.net import LOOPBACK


class FaultProxy:
    def __init__(self, target: tuple[str, int], port: int = 0, record: bool = False):
        self.target = target
        self.latency_s = 0.0
        self.rate_bps: float | None = None
        self.record = record
        self.bytes_seen = bytearray()
        self.bytes_forwarded = 0
        self.resets = 0
        self._stalled_until = 0.0  # monotonic; inf: for ever
        self._cond = threading.Condition()
        self._conns: list[socket.socket] = []
        self._closed = False
        self._lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._lsock.bind((LOOPBACK, port))
        self._lsock.listen(16)
        self.port = self._lsock.getsockname()[1]

    @property
    def endpoint(self) -> str:
        return f"tcp/{LOOPBACK}:{self.port}"

    def start(self) -> "FaultProxy":
        threading.Thread(target=self._accept, daemon=True, name="proxy-accept").start()
        return self

    # --- faults -------------------------------------------------------------------
    def stall(self, seconds: float | None) -> None:
        with self._cond:
            self._stalled_until = float("inf") if seconds is None else time.monotonic() + seconds
            self._cond.notify_all()

    def resume(self) -> None:
        self.stall(0.0)

    @property
    def stalled(self) -> bool:
        return time.monotonic() < self._stalled_until

    def reset(self) -> None:
        """Every open connection closed at once with an RST (SO_LINGER 0)."""
        with self._cond:
            conns, self._conns = self._conns, []
            self.resets += 1
        for s in conns:
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                s.close()
            except OSError:
                pass

    def close(self) -> None:
        self._closed = True
        try:
            self._lsock.close()
        except OSError:
            pass
        self.reset()
        self.resume()

    # --- the pumps -------------------------------------------------------------------
    def _accept(self) -> None:
        while not self._closed:
            try:
                client, _ = self._lsock.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(self.target, timeout=5)
                upstream.settimeout(None)
            except OSError:
                client.close()
                continue
            with self._cond:
                self._conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                q: collections.deque = collections.deque()
                threading.Thread(target=self._read, args=(a, b, q), daemon=True).start()
                threading.Thread(target=self._write, args=(b, a, q), daemon=True).start()

    def _read(self, src: socket.socket, dst: socket.socket, q: collections.deque) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            with self._cond:
                q.append((time.monotonic() + self.latency_s, data))
                self._cond.notify_all()
            if not data:
                return

    def _write(self, dst: socket.socket, src: socket.socket, q: collections.deque) -> None:
        while True:
            with self._cond:
                while not q or self.stalled or q[0][0] > time.monotonic():
                    if self._closed and not q:
                        return
                    now = time.monotonic()
                    wait = 0.5
                    if self.stalled:
                        wait = min(wait, self._stalled_until - now)
                    elif q:
                        wait = min(wait, q[0][0] - now)
                    self._cond.wait(max(wait, 0.001))
                _, data = q.popleft()
            if not data:
                for s in (dst, src):
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                return
            if self.record:
                self.bytes_seen += data
            try:
                dst.sendall(data)
            except OSError:
                return
            self.bytes_forwarded += len(data)
            if self.rate_bps:
                time.sleep(len(data) / self.rate_bps)
