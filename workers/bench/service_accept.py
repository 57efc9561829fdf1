"""The [service] benchmark, phase 1: the API's accept path under `clients` concurrent uploaders,
and an optional py-spy profile of the API during a second window (workers/bench/service_bench.py).

The load generator shares the machine with the API, so it must cost little: each client is one
keep-alive asyncio stream that writes a multipart POST assembled from bytes prepared before the
timed window and reads the response head and body by Content-Length. (httpx cost 2.2 ms of CPU
per upload here, nearly what the API itself spends.)
"""
from __future__ import annotations

import asyncio
import os
import statistics
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

from workers.bench.service_procs import (ACCEPT_TARGET_P99_MS, ACCEPT_TARGET_PER_S, Service, _cpu_s, _fmt, _pct,
                                         _redis_cpu_s, jpeg_variant)

BOUNDARY = "cadposebenchboundary7c1f"


# -- 1. accept path ------------------------------------------------------------------------------
@dataclass
class AcceptStats:
    accepted: int = 0
    elapsed_s: float = 0.0
    latencies_ms: list[float] = field(default_factory=list)
    errors: Counter = field(default_factory=Counter)
    upload_sizes: list[int] = field(default_factory=list)
    cpu: dict = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return self.accepted / self.elapsed_s if self.elapsed_s else 0.0


def multipart_post(host: str, path: str, filename: str, data: bytes) -> bytes:
    """One complete HTTP/1.1 request: POST path with the photo as the multipart field `image`."""
    body = (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"{filename}\"\r\n"
            f"Content-Type: image/jpeg\r\n\r\n").encode() + data + f"\r\n--{BOUNDARY}--\r\n".encode()
    head = (f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\n"
            f"Content-Length: {len(body)}\r\nConnection: keep-alive\r\n\r\n").encode()
    return head + body


async def read_response(reader: asyncio.StreamReader) -> tuple[int, bytes]:
    """(status, body) of one HTTP/1.1 response with a Content-Length (what uvicorn sends here)."""
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split()[1])
    length = 0
    for line in lines[1:]:
        if line[:15].lower() == b"content-length:":
            length = int(line[15:])
    return status, await reader.readexactly(length)


async def _accept_load(base_url: str, uploads: list[bytes], clients: int, duration_s: float, stats: AcceptStats,
                       cpu_probe, n_prepared: int = 512) -> None:
    url = urlsplit(base_url)
    # distinct uploads (a COM segment each), assembled before the clock starts
    requests = [multipart_post(url.netloc, "/v1/jobs", f"photo-{k}.jpg", jpeg_variant(uploads[k % len(uploads)], k))
                for k in range(n_prepared)]
    counter = iter(range(10**12))
    deadline = None
    warm, ended = [0], [0.0]

    async def one(conn, record: bool) -> None:
        reader, writer = conn
        k = next(counter)
        t = time.perf_counter()
        try:
            writer.write(requests[k % n_prepared])
            await writer.drain()
            status, _ = await read_response(reader)
        except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
            status = type(exc).__name__
        ms = (time.perf_counter() - t) * 1000
        if record:
            if status == 202:
                stats.accepted += 1
                stats.latencies_ms.append(ms)
            else:
                stats.errors[str(status)] += 1

    async def client_task() -> None:
        conn = await asyncio.open_connection(url.hostname, url.port)
        try:
            for _ in range(2):  # warm-up: connection set up, not counted
                await one(conn, record=False)
            warm[0] += 1
            await start.wait()
            while time.perf_counter() < deadline:
                await one(conn, record=True)
            ended[0] = max(ended[0], time.perf_counter())  # the window ends with the last response
        finally:
            conn[1].close()

    start = asyncio.Event()
    tasks = [asyncio.create_task(client_task()) for _ in range(clients)]
    t_warm = time.perf_counter()
    while warm[0] < clients and time.perf_counter() - t_warm < 10 and not any(t.done() for t in tasks):
        await asyncio.sleep(0.02)  # the timed window starts once every client is warm
    before = cpu_probe()
    t0 = time.perf_counter()
    deadline = t0 + duration_s
    start.set()
    progress = _progress(duration_s, "accept")
    pending = set(tasks)
    while pending:
        _, pending = await asyncio.wait(pending, timeout=0.25)
        progress(time.perf_counter() - t0)
    after = cpu_probe()
    progress(None)
    stats.elapsed_s = (ended[0] or time.perf_counter()) - t0
    stats.cpu = {k: after[k] - before[k] for k in before}
    for t in tasks:
        t.result()


def _progress(total: float, desc: str):
    try:
        from tqdm import tqdm

        bar = tqdm(total=round(total, 1), desc=desc, unit="s", file=sys.stderr, leave=False,
                   bar_format="{desc}: {bar} {n:.1f}/{total:.1f} s")
    except ImportError:
        bar = None
    state = {"n": 0.0}

    def update(t):
        if bar is None:
            return
        if t is None:
            bar.close()
            return
        t = min(t, total)
        bar.update(round(t - state["n"], 2))
        state["n"] = t

    return update


def accept_path(svc: Service, redis_url: str, uploads: list[bytes], clients: int, duration_s: float) -> AcceptStats:
    stats = AcceptStats(upload_sizes=[len(u) for u in uploads])
    bench_pid = os.getpid()

    def cpu_probe() -> dict:
        return {"api (uvicorn)": svc.api_cpu_s(), "redis-server": _redis_cpu_s(redis_url),
                "load generator": _cpu_s(bench_pid)}

    asyncio.run(_accept_load(svc.base_url, uploads, clients, duration_s, stats, cpu_probe))
    return stats


PROFILE_HZ = 200
PROFILE_BUCKETS = [  # (label, frames any of which puts a sample in the bucket; all_of: frames all required)
    ("HTTP/1.1 parsing and socket reads (uvicorn's httptools or h11 protocol, the loop's transport)",
     ["H11Protocol.data_received", "HttpToolsProtocol.data_received", "RequestResponseCycle.receive ("], None),
    ("multipart form parsing (starlette MultiPartParser, python-multipart)", ["Request._get_form ("], None),
    ("sync dependencies hopping to the threadpool (get_queue, app_settings, require_api_key)",
     None, ["solve_dependencies (", "run_in_threadpool ("]),
    ("endpoint `create_job`, all of it", ["create_job (app/routes/jobs.py"], None),
    ("↳ `read_photo`: read the UploadFile, probe the header (PIL)", ["read_photo (app/uploads.py"], None),
    ("↳ `JobQueue.enqueue`: blocking Redis calls (XINFO GROUPS, then SET+HSET+ZADD+XADD)",
     ["JobQueue.enqueue (app/queue.py"], None),
    ("↳ `with_links` (url_for)", ["with_links (app/routes/jobs.py"], None),
    ("sending the 202 (JSONResponse, protocol writes)", ["RequestResponseCycle.send ("], None),
    ("access log line (logging)", ["Logger.info (", "Logger._log ("], None),
]


def _parse_raw_profile(path: Path) -> tuple[int, list[list[str]], list[int]]:
    stacks, counts = [], []
    for line in path.read_text(errors="replace").splitlines():
        stack, _, n = line.rpartition(" ")
        if stack and n.isdigit():
            stacks.append(stack.split(";"))
            counts.append(int(n))
    return sum(counts), stacks, counts


def summarise_profile(path: Path) -> dict:
    """py-spy raw output -> {total, buckets: [(label, share)], top_self: [(frame, share)]}."""
    total, stacks, counts = _parse_raw_profile(path)
    if not total:
        return {"total": 0, "buckets": [], "top_self": []}
    buckets = []
    in_any = [False] * len(stacks)
    for label, any_of, all_of in PROFILE_BUCKETS:
        n = 0
        for k, (frames, c) in enumerate(zip(stacks, counts)):
            joined = ";".join(frames)
            if (any_of and any(f in joined for f in any_of)) or (all_of and all(f in joined for f in all_of)):
                n += c
                in_any[k] = True
        buckets.append((label, n / total))
    rest = sum(c for c, hit in zip(counts, in_any) if not hit)
    buckets.append(("everything else (event loop, anyio/starlette/FastAPI plumbing, middleware)", rest / total))
    self_time = Counter()
    for frames, c in zip(stacks, counts):
        self_time[frames[-1]] += c
    return {"total": total, "buckets": buckets,
            "top_self": [(f, c / total) for f, c in self_time.most_common(8)]}


def profile_accept(svc: Service, uploads: list[bytes], clients: int, seconds: float, py_spy: str,
                   out_dir: Path) -> dict:
    """A second, profiled load window: py-spy samples the API process (threads holding the GIL
    only, without pausing it) while the same load runs; its rate is reported, not the main one."""
    raw = out_dir / "api-profile.txt"
    cmd = [py_spy, "record", "-p", str(svc.proc.pid), "-d", str(max(1, round(seconds))), "-r", str(PROFILE_HZ), "--gil", "--subprocesses",
           "--nonblocking", "-f", "raw", "-o", str(raw)]
    prof = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        stats = AcceptStats(upload_sizes=[len(u) for u in uploads])
        asyncio.run(_accept_load(svc.base_url, uploads, clients, seconds, stats, lambda: {}))
        _, err = prof.communicate(timeout=seconds + 20)
    finally:
        if prof.poll() is None:
            prof.kill()
            prof.wait()
    if not raw.exists():
        raise RuntimeError(f"py-spy wrote no profile: {err.decode(errors='replace')[-300:]}")
    summary = summarise_profile(raw)
    summary["rate"] = stats.rate
    summary["seconds"] = stats.elapsed_s
    # GIL-held milliseconds per accepted upload (samples are 1/PROFILE_HZ apart; py-spy may drop some)
    summary["gil_ms_per_upload"] = summary["total"] * 1000 / PROFILE_HZ / stats.accepted if stats.accepted else float("nan")
    return summary



def _accept_analysis(st: AcceptStats, clients: int, api_workers: int) -> list[str]:
    """Where the accept path's time goes, from the CPU accounting of the timed window."""
    if not st.accepted:
        return []
    per = {k: v * 1000 / st.accepted for k, v in st.cpu.items()}
    api = per.get("api (uvicorn)", float("nan"))
    total = sum(v for v in per.values() if v == v)
    cores = os.cpu_count() or 1
    busy = sum(v for v in st.cpu.values() if v == v) / st.elapsed_s
    lat_mean = statistics.mean(st.latencies_ms)
    return [
        "Where the time goes:",
        "",
        f"- The API is {api_workers} uvicorn process(es) (one event loop and one GIL each, so at most one core "
        f"each). It spends {api:.2f} ms of CPU per accepted upload, so with {min(api_workers, cores)} core(s) to "
        f"itself it could accept at most ~{min(api_workers, cores) * 1000 / api:.0f} uploads/s; it kept "
        f"{st.cpu.get('api (uvicorn)', 0) / st.elapsed_s:.2f} cores busy in the window.",
        f"- The load generator (raw asyncio streams, in this process) costs {per.get('load generator', float('nan')):.2f} ms and "
        f"Redis {per.get('redis-server', float('nan')):.2f} ms of CPU per upload, on the same {cores} cores: "
        f"{total:.2f} ms per upload in all, a ceiling of ~{cores * 1000 / total:.0f} uploads/s for this machine "
        f"even with perfect overlap; the three used {busy:.2f} of {cores} cores.",
        f"- Latency follows from the rate: with {clients} clients always waiting on a request, the mean latency "
        f"is clients / rate = {clients / st.rate * 1000:.0f} ms (measured mean {lat_mean:.0f} ms); a p99 of "
        f"{ACCEPT_TARGET_P99_MS:.0f} ms at {clients} clients needs a mean well below that, i.e. a rate well above "
        f"{clients * 1000 / ACCEPT_TARGET_P99_MS:.0f} uploads/s. The latencies are measured in the client, so they "
        "also include the time a response waits for the load generator's own busy event loop.",
        "",
    ]


def _profile_section(prof: dict | None, st: AcceptStats | None, note: str | None) -> list[str]:
    if prof is None:
        return [f"API profile: not taken ({note})." if note else "API profile: not taken.", ""]
    api_per = (st.cpu.get("api (uvicorn)", float("nan")) * 1000 / st.accepted) if st and st.accepted else float("nan")
    gil = prof["gil_ms_per_upload"]
    out = [f"API profile: py-spy sampled the API process at {PROFILE_HZ} Hz (only the thread holding the GIL, "
           f"without pausing it) during a second {prof['seconds']:.1f} s window of the same load, which ran at "
           f"{prof['rate']:.0f} uploads/s while sampled: {prof['total']} samples, i.e. ~{_fmt(gil, 2)} ms of "
           f"GIL-held Python per upload of the {_fmt(api_per, 2)} ms CPU above (the rest is socket syscalls and "
           "kernel time outside the GIL). Buckets overlap (↳: part of the nearest unmarked row above):", "",
           "| where (API process) | share of samples | ~GIL ms per upload |", "| --- | --- | --- |"]
    for label, share in prof["buckets"]:
        out.append(f"| {label} | {share * 100:.1f}% | {_fmt(share * gil, 2)} |")
    out += ["", "| top frames by own time | share |", "| --- | --- |"]
    out += [f"| `{f}` | {share * 100:.1f}% |" for f, share in prof["top_self"]]
    out.append("")
    return out


def _accept_section(st: AcceptStats | None, clients: int, duration_s: float, note: str | None,
                    api_workers: int = 1) -> list[str]:
    out = [f"## 1. Accept path (POST /v1/jobs, API only: `cadpose serve --workers 0 --api-workers {api_workers}`)", ""]
    if st is None:
        return out + [f"not measured: {note}", ""]
    lat = st.latencies_ms
    p50, p95, p99 = _pct(lat, 50), _pct(lat, 95), _pct(lat, 99)
    ok_rate = "yes" if st.rate >= ACCEPT_TARGET_PER_S else "**no**"
    ok_p99 = "yes" if p99 <= ACCEPT_TARGET_P99_MS else "**no**"
    sizes = st.upload_sizes
    out += [
        f"{clients} concurrent clients (one keep-alive connection each, raw asyncio streams) for "
        f"{st.elapsed_s:.1f} s; uploads {min(sizes) / 1000:.0f}-{max(sizes) / 1000:.0f} KB JPEGs "
        f"(photos re-encoded; each upload made distinct by a COM segment).",
        "",
        "| metric | value | target | met |",
        "| --- | --- | --- | --- |",
        f"| accepted uploads/s | {st.rate:.1f} | >= {ACCEPT_TARGET_PER_S:.0f} | {ok_rate} |",
        f"| accepted (202) | {st.accepted} | | |",
        f"| accept latency p50 (ms) | {_fmt(p50)} | | |",
        f"| accept latency p95 (ms) | {_fmt(p95)} | | |",
        f"| accept latency p99 (ms) | {_fmt(p99)} | <= {ACCEPT_TARGET_P99_MS:.0f} | {ok_p99} |",
        f"| accept latency max (ms) | {_fmt(max(lat) if lat else float('nan'))} | | |",
        f"| upload bytes/s into the API (MB/s) | {st.rate * statistics.mean(sizes) / 1e6:.1f} | | |",
        "",
        "| errors by status | count |",
        "| --- | --- |",
    ]
    out += [f"| {k} | {v} |" for k, v in sorted(st.errors.items())] or []
    if not st.errors:
        out.append("| (none) | 0 |")
    out += ["", "CPU used during the timed window (seconds of CPU per second of wall time; the machine has "
            f"{os.cpu_count()} cores):", "", "| process | CPU s | cores busy | CPU ms per accepted upload |",
            "| --- | --- | --- | --- |"]
    for k, v in st.cpu.items():
        per = v * 1000 / st.accepted if st.accepted else float("nan")
        out.append(f"| {k} | {_fmt(v, 2)} | {_fmt(v / st.elapsed_s, 2)} | {_fmt(per, 2)} |")
    out.append("")
    out += _accept_analysis(st, clients, api_workers)
    if note:
        out += [note, ""]
    return out

