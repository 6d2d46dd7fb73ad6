"""An emulated ATI Net F/T / Axia: RDT over UDP plus its netftapi2.xml page over HTTP.

It answers RDT requests as the sensor does (start real-time streaming to the requester, a sample count or
until stopped, stop, set the device bias) and streams 36-byte records at ``rate_hz`` with a settable load.
Faults for tests and bring-up rehearsal: pause the stream, skip or swap sequence numbers, set status bits,
inject arbitrary datagrams. Run it alone as a virtual sensor::

    python -m dpaftg_ctrl.drivers.ati.emulator --host 127.0.0.1 --port 49152 --rate 1000
"""

from __future__ import annotations

import argparse
import contextlib
import http.server
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .rdt import RDT_PORT, RdtCommand, RdtDecodeError, decode_request, encode_record

__all__ = ["AtiRdtEmulator", "calibration_xml", "emulate_device", "main"]


def calibration_xml(counts_per_force: float, counts_per_torque: float, rate_hz: float) -> str:
    """A netftapi2.xml document with the fields the driver reads (SI units)."""
    return ("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<netft>\n"
            "  <prodname>dpaftg emulated Axia80</prodname>\n"
            f"  <cfgcpf>{counts_per_force:.0f}</cfgcpf>\n  <cfgcpt>{counts_per_torque:.0f}</cfgcpt>\n"
            "  <scfgfu>N</scfgfu>\n  <scfgtu>N-m</scfgtu>\n"
            f"  <comrdtrate>{rate_hz:.0f}</comrdtrate>\n  <runstat>0x00000000</runstat>\n</netft>\n")


class AtiRdtEmulator:
    """``with AtiRdtEmulator(port=0) as emu: emu.port`` -- an ephemeral RDT port on loopback by default."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, rate_hz: float = 1000.0, *,
                 counts_per_force: float = 1_000_000.0, counts_per_torque: float = 1_000_000.0,
                 serve_xml: bool = True, http_port: int = 0, noise: float = 0.0, seed: int = 0,
                 max_catch_up_s: float | None = None) -> None:
        """``max_catch_up_s``: a stall of the emulator's thread up to this long (default 20 periods) is made
        up for at once (the records it owed, in a burst, as a sensor with its own clock would have sent them);
        a longer one is skipped (counted in ``skipped``), not burst."""
        self.host = host
        self.rate_hz = float(rate_hz)
        self.max_catch_up_s = 20.0 / self.rate_hz if max_catch_up_s is None else float(max_catch_up_s)
        self.skipped = 0  # records not sent because the emulator itself stalled longer than max_catch_up_s
        self.counts_per_force = counts_per_force
        self.counts_per_torque = counts_per_torque
        self.noise = noise
        self._rng = np.random.default_rng(seed)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        self._sock.bind((host, port))
        self._sock.settimeout(0.05)
        self.port = self._sock.getsockname()[1]
        self._lock = threading.Lock()
        self._client: tuple[str, int] | None = None
        self._remaining: int | None = None  # records left to send; None = until stopped
        self._load = np.zeros(6)
        self._device_bias = np.zeros(6)
        self._status = 0
        self._skip = 0
        self._swap = False
        self._paused = False
        self.rdt_sequence = 0
        self.ft_sequence = 0
        self.sent = 0
        self.requests: list[int] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._http: http.server.ThreadingHTTPServer | None = None
        if serve_xml:
            self._http = self._make_http_server(http_port)

    # -- control ------------------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        return (self.host, self.port)

    @property
    def xml_url(self) -> str | None:
        if self._http is None:
            return None
        return f"http://{self.host}:{self._http.server_address[1]}/netftapi2.xml"

    @property
    def streaming(self) -> bool:
        with self._lock:
            return self._client is not None

    def set_load(self, wrench: Sequence[float]) -> None:
        """The wrench (N, N m, sensor frame) the emulated sensor feels from now on."""
        vec = np.asarray(wrench, dtype=float)
        if vec.shape != (6,) or not np.all(np.isfinite(vec)):
            raise ValueError(f"set_load: expected 6 finite values, got {wrench}")
        with self._lock:
            self._load = vec.copy()

    def set_status(self, status: int) -> None:
        with self._lock:
            self._status = int(status) & 0xFFFFFFFF

    def pause(self) -> None:
        """Stop sending records (a cable pulled, a sensor hung) without forgetting the client."""
        with self._lock:
            self._paused = True

    def resume(self) -> None:
        with self._lock:
            self._paused = False

    def reboot(self) -> None:
        """Forget the client and restart the sequence numbers, as a power-cycled sensor does."""
        with self._lock:
            self._client = None
            self.rdt_sequence = 0
            self.ft_sequence = 0

    def skip_sequences(self, n: int) -> None:
        """Lose the next ``n`` records on the wire (their sequence numbers are used, nothing is sent)."""
        with self._lock:
            self._skip += int(n)

    def swap_next(self) -> None:
        """Send the next two records in reverse order."""
        with self._lock:
            self._swap = True

    def send_raw(self, data: bytes) -> None:
        """Send an arbitrary datagram to the current client (fuzzing)."""
        with self._lock:
            client = self._client
        if client is not None:
            self._sock.sendto(data, client)

    # -- lifecycle ----------------------------------------------------------------------------------
    def start(self) -> AtiRdtEmulator:
        self._stop.clear()
        for target, name in ((self._serve_requests, "rdt-emu-rx"), (self._stream, "rdt-emu-tx")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        if self._http is not None:
            t = threading.Thread(target=self._http.serve_forever, kwargs={"poll_interval": 0.05},
                                 name="rdt-emu-http", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._http is not None:
            self._http.shutdown()
            self._http.server_close()
        for t in self._threads:
            t.join(timeout=1.0)
        self._threads.clear()
        self._sock.close()

    def __enter__(self) -> AtiRdtEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- threads ------------------------------------------------------------------------------------
    def _serve_requests(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self._sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                req = decode_request(data)
            except RdtDecodeError:
                continue  # the real sensor ignores what it cannot parse
            self.requests.append(req.command)
            with self._lock:
                if req.command in (RdtCommand.START_REALTIME, RdtCommand.START_BUFFERED):
                    self._client = addr
                    self._remaining = req.sample_count or None
                elif req.command == RdtCommand.STOP:
                    self._client = None
                elif req.command == RdtCommand.SET_SOFTWARE_BIAS:
                    self._device_bias = self._load.copy()

    def _next_datagrams(self) -> list[bytes]:
        with self._lock:
            if self._client is None or self._paused:
                return []
            self.ft_sequence += 1
            self.rdt_sequence += 1
            if self._skip:
                self._skip -= 1
                return []
            wrench = self._load - self._device_bias
            if self.noise:
                wrench = wrench + self._rng.normal(0.0, self.noise, 6)
            counts = [round(wrench[i] * (self.counts_per_force if i < 3 else self.counts_per_torque))
                      for i in range(6)]
            counts = [int(np.clip(c, -(1 << 31), (1 << 31) - 1)) for c in counts]
            out = [encode_record(self.rdt_sequence, self.ft_sequence, self._status, counts)]
            if self._swap:
                self._swap = False
                self.rdt_sequence += 1
                self.ft_sequence += 1
                out.insert(0, encode_record(self.rdt_sequence, self.ft_sequence, self._status, counts))
            if self._remaining is not None:
                self._remaining -= 1
                if self._remaining <= 0:
                    self._client = None
            return out

    def _stream(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            if now < next_t:
                time.sleep(min(next_t - now, 0.05))
                continue
            if now - next_t > self.max_catch_up_s:  # fell far behind (machine stalled): resynchronise
                self.skipped += int((now - next_t) / period)
                next_t = now
            next_t += period
            with self._lock:
                client = self._client
            for datagram in self._next_datagrams():
                try:
                    if client is not None:
                        self._sock.sendto(datagram, client)
                        self.sent += 1
                except OSError:
                    if self._stop.is_set():
                        return

    def _make_http_server(self, port: int) -> http.server.ThreadingHTTPServer:
        emulator = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path.split("?")[0] != "/netftapi2.xml":
                    self.send_error(404)
                    return
                body = calibration_xml(emulator.counts_per_force, emulator.counts_per_torque,
                                       emulator.rate_hz).encode()
                self.send_response(200)
                self.send_header("Content-Type", "text/xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: object) -> None:
                pass

        server = http.server.ThreadingHTTPServer((self.host, port), Handler)
        server.daemon_threads = True
        return server


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Emulated ATI Net F/T / Axia (RDT over UDP + netftapi2.xml)")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=RDT_PORT)
    parser.add_argument("--http-port", type=int, default=0, help="port of netftapi2.xml (0: any free port)")
    parser.add_argument("--rate", type=float, default=1000.0, help="RDT rate (Hz)")
    parser.add_argument("--noise", type=float, default=0.02, help="noise std (N, N m)")
    parser.add_argument("--load", type=float, nargs=6, default=[0.0] * 6, metavar="F", help="Fx Fy Fz Tx Ty Tz")
    args = parser.parse_args(argv)
    with AtiRdtEmulator(args.host, args.port, args.rate, http_port=args.http_port, noise=args.noise) as emu:
        emu.set_load(args.load)
        print(f"RDT on {emu.host}:{emu.port} at {emu.rate_hz:.0f} Hz, calibration at {emu.xml_url}", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def emulate_device(config: Any, stack: contextlib.ExitStack, workdir: Path) -> Any:
    """Start an emulator for ``config`` (an AtiNetFtConfig) on loopback; return the config pointing at it."""
    # a loaded host stalls the emulator's thread for tens of ms: it makes up for up to 1 s, like a sensor
    # with a clock of its own (dpaftg record's sample counts, check-hw's rates)
    emu = stack.enter_context(AtiRdtEmulator("127.0.0.1", 0, config.rate_hz, noise=0.02, max_catch_up_s=1.0))
    emu.set_load([0.5, -0.3, 4.0, 0.01, 0.02, -0.01])
    return config.model_copy(update={"host": "127.0.0.1", "port": emu.port, "bind_host": "127.0.0.1",
                                     "calibration_xml": emu.xml_url, "counts_per_force": None,
                                     "counts_per_torque": None})
