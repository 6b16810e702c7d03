"""Pit wall under load: the control loop's period jitter and the API latency with many telemetry clients.

Run: ``python3 bench/bench_pitwall.py [--seconds 15] [--clients 10] [--browsers] [--nice N]
[--client-cpus 1] [--track pacsim/FSG21.yaml]``.

``fsd serve``'s app runs in-process (uvicorn in a thread, simulation in real time, no viser, no MQTT). The
car is started (GO) and, once it drives, two phases of ``--seconds`` each are measured:

1. idle: no telemetry client, no API request;
2. loaded: ``--clients`` WebSocket clients reading ``/ws`` at 20 Hz (or, with ``--browsers``, that many
   headless chromium pages of the pit wall, each counting its telemetry messages) and one client calling
   the read endpoints at 10 Hz.

On the car the pit-wall browsers run on the crew's laptops, not on the car computer. ``--client-cpus 1``
models that on one host: the clients and their chromium processes are pinned to CPU 1, the stack to the
others. Without it ten chromium pages and the stack share two cores, and the stack is starved (chromium
sets its own renderer priorities, so ``--nice`` does not help).

Printed: the wall-clock phases the runtime gave the nodes and the telemetry, the ControlNode's step start
times (wall clock) as period jitter |dt - period| (p50, p99, max; target p99 <= 5 ms), how often the OS
took the CPU from the event loop's thread (and how many of the jitter outliers that explains), the
telemetry rate each client got, the API median and p95 latency, the node latencies, and the machine's
load average (other processes on the machine distort every number here).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import queue as queue_mod
import resource
import shutil
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import httpx  # noqa: E402
import uvicorn  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from autonomy.config import load_settings  # noqa: E402
from backend.app import create_app  # noqa: E402
from backend.auth import Token  # noqa: E402
from backend.session import Session, SessionOptions  # noqa: E402

TOKEN = "bench"
READS = ("/api/vehicle", "/api/as", "/api/laps", "/api/health", "/api/missions")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)


class StepTimes:
    """Wraps a node's ``step`` to record the wall time each step starts at and how often the OS had taken
    the CPU from the event loop's thread by then (involuntary context switches; Linux)."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.starts: list[float] = []
        self.switches: list[int] = []
        inner = node.step

        def step(now: float) -> None:
            self.starts.append(time.perf_counter())
            if RUSAGE_THREAD is not None:
                self.switches.append(resource.getrusage(RUSAGE_THREAD).ru_nivcsw)
            inner(now)

        node.step = step

    def window(self, t0: float, t1: float) -> np.ndarray:
        s = np.array(self.starts)
        return s[(s >= t0) & (s < t1)]

    def preemption(self, t0: float, t1: float, period_s: float, late_ms: float = 5.0) -> str:
        """How often the OS preempted the loop's thread in ``t0..t1`` and how many of the step intervals
        off by more than ``late_ms`` saw a preemption."""
        if RUSAGE_THREAD is None or len(self.switches) != len(self.starts):
            return "preemptions not measured on this OS"
        s, c = np.array(self.starts), np.array(self.switches)
        keep = (s >= t0) & (s < t1)
        s, c = s[keep], c[keep]
        if len(s) < 2:
            return "no steps"
        off = np.abs(np.diff(s) - period_s) * 1e3 > late_ms
        hit = np.diff(c) > 0
        return (
            f"loop thread preempted {int(c[-1] - c[0])} times; {int(np.sum(off & hit))} of the "
            f"{int(np.sum(off))} intervals off by > {late_ms:g} ms saw a preemption"
        )


def jitter_ms(starts: np.ndarray, period_s: float) -> dict[str, float]:
    d = np.abs(np.diff(starts) - period_s) * 1e3
    if len(d) == 0:
        return {"steps": 0}
    return {
        "steps": int(len(starts)),
        "p50_ms": round(float(np.percentile(d, 50)), 3),
        "p99_ms": round(float(np.percentile(d, 99)), 3),
        "max_ms": round(float(d.max()), 3),
    }


class WsClient(threading.Thread):
    def __init__(self, url: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.stop = url, stop
        self.stamps: list[float] = []

    def run(self) -> None:
        with connect(self.url, open_timeout=10) as ws:
            while not self.stop.is_set():
                msg = json.loads(ws.recv(timeout=5))
                if msg["type"] == "telemetry":
                    self.stamps.append(time.perf_counter())


def api_latencies(base: str, seconds: float) -> list[float]:
    out = []
    with httpx.Client(base_url=base, timeout=10) as c:
        t_end = time.perf_counter() + seconds
        i = 0
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            r = c.get(READS[i % len(READS)])
            out.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            i += 1
            time.sleep(max(0.0, 0.1 - (time.perf_counter() - t0)))
    return out


# Injected before the page's own script: the arrival time (Date.now(), epoch milliseconds) of every telemetry
# message on the page's WebSocket (/ws; not viser's, in the embedded 3D view), read back after the measuring
# window to give each page's telemetry rate.
COUNT_WS_MESSAGES = """
window.__fsdWsStamps = [];
const NativeWebSocket = window.WebSocket;
window.WebSocket = class extends NativeWebSocket {
  constructor(...args) {
    super(...args);
    if (new URL(this.url).pathname === "/ws") {
      this.addEventListener("message", (ev) => {
        if (JSON.parse(ev.data).type === "telemetry") window.__fsdWsStamps.push(Date.now());
      });
    }
  }
};
"""


def load_clients(
    port: int, n: int, seconds: float, browsers: bool, out: Any, nice: int = 0, cpus: set[int] | None = None
) -> None:
    """In a separate process (no GIL shared with the server): ``n`` clients, then the API poller.

    ``nice`` > 0 lowers the CPU priority of this process and its chromium children, and ``cpus`` (a set of
    CPU numbers) pins them to those cores (the pit wall's browsers run on other machines; here they share
    the host with the car's stack). Chromium sets its renderers' priorities itself, so only the pinning
    keeps them off the stack's cores.

    Puts ``(per-client telemetry rates [msg/s], API latencies [s], t0, t1)`` on ``out``, ``t0..t1`` the
    measuring window in ``time.perf_counter`` (CLOCK_MONOTONIC: the same clock in both processes).
    """
    if nice > 0:
        os.nice(nice)
    if cpus:
        os.sched_setaffinity(0, cpus)
    base = f"http://127.0.0.1:{port}"
    stop = threading.Event()
    clients: list[WsClient] = []
    pw = browser = None
    pages: list[Any] = []
    if browsers:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(
            executable_path=shutil.which("chromium"),
            args=[
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
            ],
        )
        for _ in range(n):
            page = browser.new_page(viewport={"width": 1366, "height": 768})
            page.add_init_script(COUNT_WS_MESSAGES)
            page.goto(base + "/")
            pages.append(page)
    else:
        clients = [WsClient(f"ws://127.0.0.1:{port}/ws", stop) for _ in range(n)]
        for c in clients:
            c.start()
    time.sleep(1.0)
    t0, w0 = time.perf_counter(), time.time()
    lat = api_latencies(base, seconds)
    t1, w1 = time.perf_counter(), time.time()
    stop.set()
    rates = []
    for page in pages:
        st = np.array(page.evaluate("window.__fsdWsStamps") or [], dtype=float) / 1e3
        st = st[(st >= w0) & (st < w1)]
        rates.append((len(st) - 1) / (st[-1] - st[0]) if len(st) > 1 else 0.0)
    if browser is not None and pw is not None:
        browser.close()
        pw.stop()
    for c in clients:
        st = np.array(c.stamps)
        st = st[(st >= t0) & (st < t1)]
        rates.append((len(st) - 1) / (st[-1] - st[0]) if len(st) > 1 else 0.0)
    out.put((rates, lat, t0, t1))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="length of each phase [s]")
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--browsers", action="store_true", help="chromium pages instead of WebSocket clients")
    ap.add_argument("--track", default="pacsim/FSG21.yaml")
    ap.add_argument(
        "--nice",
        type=int,
        default=0,
        help="niceness of the load clients (e.g. 10: they yield the CPU to the stack, as if on other machines)",
    )
    ap.add_argument(
        "--client-cpus",
        default="",
        help="comma-separated CPUs for the load clients (and their chromium processes); the stack gets the "
        "others. Models pit-wall laptops that are not the car computer. Default: none (all share every core)",
    )
    args = ap.parse_args()
    client_cpus = {int(c) for c in args.client_cpus.split(",") if c.strip()}
    stack_cpus = set(os.sched_getaffinity(0)) - client_cpus
    if client_cpus and not stack_cpus:
        ap.error("--client-cpus leaves no CPU for the stack")
    if client_cpus:
        os.sched_setaffinity(0, stack_cpus)

    settings = load_settings().updated(
        {"telemetry.enabled": False, "record.enabled": False}, only_tunable=False
    )
    session = Session(
        settings, SessionOptions(track=args.track, overlay_path=Path("/tmp/bench_pitwall_overlay.yaml"))
    )
    app = create_app(settings, session, token=Token(TOKEN, "config"))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    while not server.started:
        time.sleep(0.05)
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        r = httpx.post(base + "/api/sim/go", headers=auth, timeout=30)
        assert r.status_code == 202, r.text
        t_end = time.monotonic() + 30
        while httpx.get(base + "/api/as").json()["state"] != "driving":
            assert time.monotonic() < t_end, "the car did not reach AS Driving"
            time.sleep(0.1)
        rt = session.rt
        assert rt is not None
        control = rt.node("control")
        period = control.period_s
        times = StepTimes(control)
        time.sleep(1.0)

        t0 = time.perf_counter()
        time.sleep(args.seconds)
        t1 = time.perf_counter()
        idle = jitter_ms(times.window(t0, t1), period)
        idle_preempt = times.preemption(t0, t1, period)

        ctx = multiprocessing.get_context("spawn")
        queue = ctx.Queue()
        proc = ctx.Process(
            target=load_clients,
            args=(port, args.clients, args.seconds, args.browsers, queue, args.nice, client_cpus or None),
        )
        proc.start()
        try:
            rates, lat, t2, t3 = queue.get(timeout=args.seconds + 120)
        except queue_mod.Empty:
            raise RuntimeError("the load clients did not report") from None
        proc.join(30)
        loaded = jitter_ms(times.window(t2, t3), period)
        loaded_preempt = times.preemption(t2, t3, period)
        health = httpx.get(base + "/api/health").json()
        state = httpx.get(base + "/api/as").json()["state"]
        lat_ms = np.array(lat) * 1e3
        kind = "chromium pages" if args.browsers else "WebSocket clients"
        if args.nice > 0:
            kind += f" (nice {args.nice})"
        if client_cpus:
            kind += f" (on CPU {sorted(client_cpus)}, the stack on CPU {sorted(stack_cpus)})"
        print(f"pit wall bench: {args.track}, autocross, real time, control period {period * 1e3:.1f} ms")
        print(
            f"  load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (other processes distort the numbers)"
        )
        phases = ", ".join(f"{k} {v * 1e3:.1f}" for k, v in rt.phases.items())
        tel = app.state.broadcaster.ticker_phase_s
        print(
            f"  wall-clock phases [ms]: {phases}; telemetry "
            + (f"{tel * 1e3:.1f}" if tel is not None else "free-running")
        )
        print(f"  control step start jitter, idle:          {idle}")
        print(f"  control step start jitter, {args.clients} {kind}: {loaded}  (target p99 <= 5 ms)")
        print(f"  OS preemption, idle: {idle_preempt}")
        print(f"  OS preemption, loaded: {loaded_preempt}")
        print(
            f"  telemetry per {'page' if args.browsers else 'client'} [msg/s]: min {min(rates):.2f} "
            f"mean {np.mean(rates):.2f} (ws_rate_hz 20)"
        )
        print(
            f"  API latency over {len(lat_ms)} GETs: median {np.median(lat_ms):.2f} ms, p95 "
            f"{np.percentile(lat_ms, 95):.2f} ms, max {lat_ms.max():.2f} ms"
        )
        print(
            "  node step latency p50/p99 [ms]: "
            + ", ".join(
                f"{n['name']} {n['p50_ms']:.2f}/{n['p99_ms']:.2f}" for n in health["nodes"] if n["steps"]
            )
        )
        print(f"  AS state at the end: {state}")
    finally:
        server.should_exit = True
        th.join(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
