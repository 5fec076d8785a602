#!/usr/bin/env python3
"""Load figures of the live view's server (docs/live.md, "Load").

Starts `ihmpc hopper live --port 0` (or uses a running server with --port), then runs, in
this order and on one session:

  sequential  one client, requests back to back: latency p50 and p99; then the same with wrk,
              if it is installed (apt-get install wrk);
  concurrent  N clients (default 50) polling GET /api/state: latency p50, p99, max (this
              client makes about 1000 requests a second, so its latency is mostly its own
              queueing); then the same with wrk;
  slow        M slow clients (default 200) that connect, send a header byte every 0.5 s and
              reconnect 20 ms after each drop, while a normal client polls GET /api/state
              every 30 ms (as the page does): the normal client's answers other than 200;
  step        from the cycle (a reset), 4 concurrent POST /api/step?n=5000 (--step-n) while
              a client polls GET /api/state back to back (or every --poll-gap seconds): the
              longest GET latency during the calls, the calls' durations, and the longest time
              one request held the session (the `hold` metric of the `Server-Timing` header,
              where the server sends it).

Every request is one connection (`Connection: close`), with `Host: 127.0.0.1:PORT`. The clients
are one asyncio loop in this process (and wrk), on the same machine as the server. Python's
standard library only; every loop is bounded in time and the script stops the server it
started.

    python3 bench/live/load.py --ihmpc target/release/ihmpc
"""

import argparse
import asyncio
import json
import math
import re
import shutil
import subprocess
import sys
import time

HOST = "127.0.0.1"


async def request(port, method, target, timeout=10.0):
    """One request on a fresh connection: (status, headers, body, seconds); status 0 if the
    connection failed (refused, reset, closed without an answer, timed out)."""
    t0 = time.perf_counter()
    w = None
    try:
        r, w = await asyncio.wait_for(asyncio.open_connection(HOST, port), timeout)
        w.write(
            f"{method} {target} HTTP/1.1\r\nHost: {HOST}:{port}\r\nConnection: close\r\n\r\n".encode()
        )
        await w.drain()
        data = await asyncio.wait_for(r.read(), timeout)
    except (OSError, asyncio.TimeoutError, asyncio.IncompleteReadError):
        return 0, {}, b"", time.perf_counter() - t0
    finally:
        if w is not None:
            w.close()
    dt = time.perf_counter() - t0
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    try:
        status = int(lines[0].split()[1])
    except (IndexError, ValueError):
        return 0, {}, b"", dt
    headers = {}
    for line in lines[1:]:
        k, _, v = line.partition(":")
        headers[k.strip().lower()] = v.strip()
    return status, headers, body, dt


def hold_ms(headers):
    """The `hold` duration (ms) of a `Server-Timing` header, or None."""
    m = re.search(r"hold;dur=([0-9.]+)", headers.get("server-timing", ""))
    return float(m.group(1)) if m else None


def pct(values, q):
    """Nearest-rank percentile."""
    s = sorted(values)
    return s[max(0, min(len(s) - 1, math.ceil(q * len(s)) - 1))]


def ms(x):
    return f"{1e3 * x:.2f} ms"


async def sim_time(port):
    status, _, body, _ = await request(port, "GET", "/api/state")
    return json.loads(body)["time"] if status == 200 else None


async def sequential(port, count):
    lat, bad = [], 0
    for _ in range(count):
        status, _, _, dt = await request(port, "GET", "/api/state")
        lat.append(dt)
        bad += status != 200
    print(f"sequential: {count} GET /api/state, p50 {ms(pct(lat, 0.5))}, p99 {ms(pct(lat, 0.99))}, "
          f"not 200: {bad}")
    print(await wrk(port, 1, 5))


async def concurrent(port, clients, seconds):
    end = time.perf_counter() + seconds
    lat, bad = [], [0]

    async def client():
        while time.perf_counter() < end:
            status, _, _, dt = await request(port, "GET", "/api/state")
            lat.append(dt)
            bad[0] += status != 200

    t0, wall = await sim_time(port), time.perf_counter()
    await asyncio.gather(*(client() for _ in range(clients)))
    t1, wall = await sim_time(port), time.perf_counter() - wall
    print(f"concurrent: {clients} clients for {seconds} s, {len(lat)} GET /api/state "
          f"({len(lat) / seconds:.0f}/s), p50 {ms(pct(lat, 0.5))}, p99 {ms(pct(lat, 0.99))}, "
          f"max {ms(max(lat))}, not 200: {bad[0]}, clock {(t1 - t0) / wall:.3f} x real time")
    print(await wrk(port, clients, seconds))


async def wrk(port, connections, seconds):
    """wrk's figures for `connections` clients polling GET /api/state for `seconds`, and the
    clock's rate meanwhile."""
    if shutil.which("wrk") is None:
        return f"wrk -c{connections}: not installed"
    t0, wall = await sim_time(port), time.perf_counter()
    proc = await asyncio.create_subprocess_exec(
        "wrk", "-t1", f"-c{connections}", f"-d{seconds:.0f}s", "--latency",
        f"http://{HOST}:{port}/api/state", stdout=subprocess.PIPE)
    out = (await proc.communicate())[0].decode()
    t1, wall = await sim_time(port), time.perf_counter() - wall

    def pick(pattern, default="?"):
        m = re.search(pattern, out)
        return m.group(1) if m else default

    count, rate = pick(r"([0-9.]+) requests in"), pick(r"Requests/sec: +([0-9.]+)")
    p50, p99 = pick(r"50% +([0-9.]+[mu]?s)"), pick(r"99% +([0-9.]+[mu]?s)")
    top = pick(r"Latency +\S+ +\S+ +(\S+)")
    not_2xx = pick(r"Non-2xx or 3xx responses: (\d+)", "0")
    errors = pick(r"Socket errors: (.*)", "none")
    return (f"  wrk -t1 -c{connections} -d{seconds:.0f}s: {count} GET /api/state ({rate}/s), "
            f"p50 {p50}, p99 {p99}, max {top}, not 2xx: {not_2xx}, socket errors: {errors}, "
            f"clock {(t1 - t0) / wall:.3f} x real time")


async def slow(port, clients, seconds):
    end = time.perf_counter() + seconds
    drops = [0]

    async def slow_client():
        while time.perf_counter() < end:
            w = None
            try:
                r, w = await asyncio.open_connection(HOST, port)
                w.write(f"GET /api/state HTTP/1.1\r\nHost: {HOST}:{port}\r\nX-Slow: ".encode())
                while time.perf_counter() < end:
                    await w.drain()
                    try:
                        # An answer or a close from the server ends this connection.
                        if await asyncio.wait_for(r.read(1024), 0.5) == b"":
                            break
                        await r.read()
                        break
                    except asyncio.TimeoutError:
                        w.write(b"a")
            except OSError:
                pass
            finally:
                if w is not None:
                    w.close()
            drops[0] += 1
            await asyncio.sleep(0.02)

    async def normal():
        await asyncio.sleep(2.0)  # the slow clients connect first
        lat, codes = [], {}
        while time.perf_counter() < end:
            status, _, _, dt = await request(port, "GET", "/api/state")
            lat.append(dt)
            codes[status] = codes.get(status, 0) + 1
            await asyncio.sleep(0.03)
        return lat, codes

    t0, wall = await sim_time(port), time.perf_counter()
    results = await asyncio.gather(normal(), *(slow_client() for _ in range(clients)))
    t1, wall = await sim_time(port), time.perf_counter() - wall
    lat, codes = results[0]
    bad = sum(n for c, n in codes.items() if c != 200)
    print(f"slow: {clients} slow clients for {seconds} s ({drops[0]} connections ended), normal "
          f"client: {len(lat)} GET /api/state, not 200: {bad} (statuses {codes}, 0 = no answer), "
          f"p50 {ms(pct(lat, 0.5))}, p99 {ms(pct(lat, 0.99))}, max {ms(max(lat))}, "
          f"clock {(t1 - t0) / wall:.3f} x real time")


async def step(port, calls, n, gap):
    done = [False]
    holds = []

    async def stepper():
        status, headers, body, dt = await request(port, "POST", f"/api/step?n={n}", timeout=300)
        h = hold_ms(headers)
        if h is not None:
            holds.append(h)
        return status, dt

    async def poller():
        lat = []
        while not done[0]:
            status, headers, _, dt = await request(port, "GET", "/api/state", timeout=300)
            lat.append(dt)
            h = hold_ms(headers)
            if h is not None:
                holds.append(h)
            await asyncio.sleep(gap)
        return lat

    # From the cycle's first state, as a fresh session starts.
    await request(port, "POST", "/api/reset?start=cycle")
    poll = asyncio.ensure_future(poller())
    await asyncio.sleep(0.2)
    steps = await asyncio.gather(*(stepper() for _ in range(calls)))
    done[0] = True
    lat = await poll
    durations = ", ".join(f"{s} in {dt:.2f} s" for s, dt in steps)
    _, _, body, _ = await request(port, "GET", "/api/state")
    end = json.loads(body)
    longest = f"{max(holds):.1f} ms" if holds else "not reported by this server"
    every = f"every {gap} s" if gap else "back to back"
    print(f"step: {calls} x POST /api/step?n={n}: {durations}; GET /api/state ({every}) during them: "
          f"{len(lat)}, max {ms(max(lat))}, p99 {ms(pct(lat, 0.99))}; longest session hold "
          f"by one request: {longest}; then step {end['step']}, {end['status']}, mean speed "
          f"{end['mean_speed']:.2f} m/s")


async def main(args, port):
    runs = {
        "sequential": lambda: sequential(port, args.sequential),
        "concurrent": lambda: concurrent(port, args.clients, args.seconds),
        "slow": lambda: slow(port, args.slow_clients, args.seconds * 2),
        "step": lambda: step(port, 4, args.step_n, args.poll_gap),
    }
    for name in args.only or runs:
        await runs[name]()


def start(ihmpc):
    """Start `ihmpc hopper live --port 0`; the process and its port once it serves."""
    p = subprocess.Popen(
        [ihmpc, "hopper", "live", "--port", "0", "--exit-after", "1800"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    t0 = time.perf_counter()
    line = p.stdout.readline()
    print(f"ihmpc hopper live: serving after {time.perf_counter() - t0:.1f} s (the offline stages)")
    m = re.match(r"live view: http://127\.0\.0\.1:(\d+)/", line)
    if not m:
        p.kill()
        sys.exit(f"unexpected first line from ihmpc: {line!r}")
    return p, int(m.group(1))


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ihmpc", help="the ihmpc binary to start (else --port of a running server)")
    ap.add_argument("--port", type=int, help="port of a running `ihmpc hopper live` on 127.0.0.1")
    ap.add_argument("--sequential", type=int, default=1000, help="sequential requests")
    ap.add_argument("--clients", type=int, default=50, help="concurrent polling clients")
    ap.add_argument("--slow-clients", type=int, default=200, help="slow clients")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of the concurrent run")
    ap.add_argument("--only", action="append", choices=["sequential", "concurrent", "slow", "step"],
                    help="run only this part (repeatable)")
    ap.add_argument("--step-n", type=int, default=5000, help="steps of each call in the step part")
    ap.add_argument("--poll-gap", type=float, default=0.0,
                    help="seconds between the step part's GET /api/state (default: back to back)")
    args = ap.parse_args()
    if (args.ihmpc is None) == (args.port is None):
        ap.error("give --ihmpc or --port")
    proc = None
    port = args.port
    if args.ihmpc:
        proc, port = start(args.ihmpc)
    try:
        asyncio.run(main(args, port))
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()
