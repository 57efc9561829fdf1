"""The [service] benchmark: the API's accept path, end-to-end jobs through the queue, and the
queue's overhead per job beyond `Pipeline.estimate()`.

1. **Accept path** -- `cadpose serve --workers 0` (API only, REDIS_URL set), `clients` concurrent
   httpx.AsyncClient tasks POST ~200 KB JPEGs to /v1/jobs for `duration_s`: accepted uploads/s,
   accept latency percentiles, errors by status, and the CPU each process used in the window.
2. **End to end** at 1 and 2 local workers: `e2e_jobs` photos, 4 concurrent clients, each job
   polled until final: jobs/s, latency percentiles, succeeded/failed.
3. **Queue overhead**: `estimate()` in process on the same photos vs sequential single-client jobs
   at 1 worker; the job records' timestamps and `timings_ms.total` split the difference.

    python -c "from workers.bench.service_bench import service_bench; print(service_bench())"

Every phase FLUSHes the Redis DB of `redis_url` before and after it (use a DB of its own:
the default is DB 12). Subprocesses are stopped with SIGTERM, then SIGKILL of their process group,
whatever happens; the whole run is bounded by `budget_s`.
"""
from __future__ import annotations

import asyncio
import io
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np

FINAL = {"succeeded", "failed", "cancelled"}
ACCEPT_TARGET_PER_S = 300.0
ACCEPT_TARGET_P99_MS = 50.0
OVERHEAD_TARGET_MS = 5.0
TARGET_UPLOAD_BYTES = 200_000
E2E_CLIENTS = 4


# -- helpers ---------------------------------------------------------------------------------------
_T0 = [time.monotonic()]


def _log(msg: str) -> None:
    print(f"[service-bench {time.monotonic() - _T0[0]:6.1f} s] {msg}", file=sys.stderr, flush=True)


def _pct(values, q: float) -> float:
    return float(np.percentile(np.asarray(values, float), q)) if len(values) else float("nan")


def _fmt(x: float, nd: int = 1) -> str:
    return "n/a" if x is None or x != x else f"{x:.{nd}f}"


def _ts(iso: str) -> float:
    return datetime.fromisoformat(iso).timestamp()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flush_db(redis_url: str) -> None:
    import redis

    r = redis.Redis.from_url(redis_url)
    try:
        r.flushdb()
    finally:
        r.close()


def photo_files(photos_dir: Path) -> list[Path]:
    files = sorted(p for p in Path(photos_dir).iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".webp"))
    if not files:
        raise FileNotFoundError(f"no photos in {photos_dir}")
    return files


def reencode_jpeg(path: Path, target_bytes: int = TARGET_UPLOAD_BYTES, tol: float = 0.08) -> bytes:
    """The photo as a JPEG of about target_bytes: bisect the quality; upscale if even q=95 is small."""
    from PIL import Image

    img = Image.open(path).convert("RGB")

    def enc(im, q: int) -> bytes:
        buf = io.BytesIO()
        im.save(buf, "JPEG", quality=q)
        return buf.getvalue()

    for _ in range(4):
        lo, hi, best = 10, 95, None
        while lo <= hi:
            q = (lo + hi) // 2
            data = enc(img, q)
            if best is None or abs(len(data) - target_bytes) < abs(len(best) - target_bytes):
                best = data
            if abs(len(data) - target_bytes) <= tol * target_bytes:
                return data
            lo, hi = (q + 1, hi) if len(data) < target_bytes else (lo, q - 1)
        if len(best) >= target_bytes * (1 - tol):
            return best
        f = min(2.0, (target_bytes / len(best)) ** 0.5 * 1.05)  # too small even at q=95: more pixels
        img = img.resize((round(img.width * f), round(img.height * f)), Image.LANCZOS)
    return best


def jpeg_variant(base: bytes, k: int) -> bytes:
    """The JPEG with a COM segment carrying k right after SOI: distinct bytes, same pixels."""
    payload = f"cadpose-bench {k:012d}".encode()
    return base[:2] + b"\xff\xfe" + (len(payload) + 2).to_bytes(2, "big") + payload + base[2:]


def _cpu_s(pid: int | None = None) -> float:
    import psutil

    try:
        t = psutil.Process(pid).cpu_times() if pid else psutil.Process().cpu_times()
        return t.user + t.system
    except psutil.Error:
        return float("nan")


def _redis_cpu_s(redis_url: str) -> float:
    import redis

    r = redis.Redis.from_url(redis_url)
    try:
        info = r.info("cpu")
        return float(info["used_cpu_user"]) + float(info["used_cpu_sys"])
    except redis.RedisError:
        return float("nan")
    finally:
        r.close()


# -- the service as a subprocess ---------------------------------------------------------------------
@dataclass
class Service:
    proc: subprocess.Popen
    base_url: str
    log_path: Path
    workers: int

    def log_tail(self, n: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""

    def children(self):
        import psutil

        try:
            return psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.Error:
            return []


def _cadpose_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "cadpose"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]


def stop_process(proc: subprocess.Popen, term_wait_s: float = 20.0) -> None:
    """SIGTERM the serve process (it stops its workers), wait, then SIGKILL its process group."""
    if proc.poll() is None:
        try:
            proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=term_wait_s)
        except subprocess.TimeoutExpired:
            pass
    try:  # anything left in the group (workers, the cache build), started by us in a new session
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass


@contextmanager
def serve(workers: int, redis_url: str, data_dir: Path | None, log_dir: Path, ready_timeout_s: float):
    """`cadpose serve --port <free> --workers N`; yields a Service once /healthz answers (and, with
    workers, /readyz is ready with N workers); always stopped on exit."""
    port = free_port()
    env = dict(os.environ, REDIS_URL=redis_url, PYTHONUNBUFFERED="1")
    if data_dir is not None:
        env["CADPOSE_DATA_DIR"] = str(data_dir)
    log_path = log_dir / f"serve-w{workers}-{port}.log"
    logf = open(log_path, "wb")
    cmd = _cadpose_cmd() + ["serve", "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers)]
    _log(f"starting {' '.join(cmd[-7:])} (log {log_path})")
    proc = subprocess.Popen(cmd, env=env, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    svc = Service(proc, f"http://127.0.0.1:{port}", log_path, workers)
    try:
        _wait_ready(svc, ready_timeout_s)
        yield svc
    finally:
        _log(f"stopping serve (workers={workers})")
        stop_process(proc)
        logf.close()


def _wait_ready(svc: Service, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    with httpx.Client(timeout=2.0) as c:
        while True:
            if svc.proc.poll() is not None:
                raise RuntimeError(f"cadpose serve exited with {svc.proc.returncode}:\n{svc.log_tail()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"cadpose serve not ready after {timeout_s:.0f} s:\n{svc.log_tail()}")
            try:
                if svc.workers == 0:
                    if c.get(svc.base_url + "/healthz").status_code == 200:
                        break
                else:
                    r = c.get(svc.base_url + "/readyz")
                    checks = r.json().get("checks", {})
                    if r.status_code == 200 and int(checks.get("workers", 0)) >= svc.workers:
                        _log(f"ready: {checks}")
                        break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.2)
        # `serve` also starts a render-cache build; with the cache built it only checks and exits,
        # but wait for it so that it does not share the CPUs with the measurement
        while time.monotonic() < deadline:
            if not any("cache" in " ".join(_cmdline(p)) for p in svc.children()):
                return
            time.sleep(0.2)


def _cmdline(p) -> list[str]:
    try:
        return p.cmdline()
    except Exception:
        return []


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


async def _accept_load(base_url: str, uploads: list[bytes], clients: int, duration_s: float, stats: AcceptStats,
                       cpu_probe) -> None:
    counter = iter(range(10**12))
    deadline = None
    warm, ended = [0], [0.0]

    async def one(c: httpx.AsyncClient, record: bool) -> None:
        k = next(counter)
        data = jpeg_variant(uploads[k % len(uploads)], k)
        t = time.perf_counter()
        try:
            r = await c.post("/v1/jobs", files={"image": (f"photo-{k}.jpg", data, "image/jpeg")})
            status = r.status_code
        except httpx.HTTPError as exc:
            status = type(exc).__name__
        ms = (time.perf_counter() - t) * 1000
        if record:
            if status == 202:
                stats.accepted += 1
                stats.latencies_ms.append(ms)
            else:
                stats.errors[str(status)] += 1

    async def client_task(c: httpx.AsyncClient) -> None:
        for _ in range(2):  # warm-up: connection set up, not counted
            await one(c, record=False)
        warm[0] += 1
        await start.wait()
        while time.perf_counter() < deadline:
            await one(c, record=True)
        ended[0] = max(ended[0], time.perf_counter())  # the window ends with the last response

    start = asyncio.Event()
    limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
    cs = [httpx.AsyncClient(base_url=base_url, timeout=30.0, limits=limits) for _ in range(clients)]
    try:
        tasks = [asyncio.create_task(client_task(c)) for c in cs]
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
    finally:
        for c in cs:
            await c.aclose()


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
        return {"api (uvicorn)": _cpu_s(svc.proc.pid), "redis-server": _redis_cpu_s(redis_url),
                "load generator": _cpu_s(bench_pid)}

    asyncio.run(_accept_load(svc.base_url, uploads, clients, duration_s, stats, cpu_probe))
    return stats


PROFILE_HZ = 200
PROFILE_BUCKETS = [  # (label, frames any of which puts a sample in the bucket; all_of: frames all required)
    ("HTTP/1.1 parsing and socket reads (uvicorn h11 protocol, asyncio transport)",
     ["H11Protocol.data_received", "RequestResponseCycle.receive ("], None),
    ("multipart form parsing (starlette MultiPartParser, python-multipart)", ["Request._get_form ("], None),
    ("sync dependencies hopping to the threadpool (get_queue, app_settings, require_api_key)",
     None, ["solve_dependencies (", "run_in_threadpool ("]),
    ("endpoint `create_job`, all of it", ["create_job (app/routes/jobs.py"], None),
    ("↳ `read_photo`: read the UploadFile, probe the header (PIL)", ["read_photo (app/uploads.py"], None),
    ("↳ `JobQueue.enqueue`: blocking Redis calls (XINFO GROUPS, then SET+HSET+ZADD+XADD)",
     ["JobQueue.enqueue (app/queue.py"], None),
    ("↳ `with_links` (url_for)", ["with_links (app/routes/jobs.py"], None),
    ("sending the 202 (JSONResponse, h11 writes)", ["RequestResponseCycle.send ("], None),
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
    cmd = [py_spy, "record", "-p", str(svc.proc.pid), "-d", str(max(1, round(seconds))), "-r", str(PROFILE_HZ), "--gil",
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


# -- 2. end to end ----------------------------------------------------------------------------------
@dataclass
class JobSample:
    job_id: str | None = None
    status: str = "error"
    accept_ms: float = float("nan")
    e2e_ms: float = float("nan")
    t_submit: float = 0.0  # wall clock (time.time) at the POST
    t_seen: float = 0.0  # wall clock when the final status was seen
    created: float = float("nan")  # job record timestamps (server clock, same machine)
    finished: float = float("nan")
    compute_ms: float = float("nan")  # result.timings_ms.total
    error: str | None = None

    @property
    def before_created_ms(self) -> float:
        return (self.created - self.t_submit) * 1000

    @property
    def span_ms(self) -> float:
        return (self.finished - self.created) * 1000

    @property
    def after_finished_ms(self) -> float:
        return (self.t_seen - self.finished) * 1000


@dataclass
class E2EStats:
    workers: int
    clients: int
    samples: list[JobSample]
    elapsed_s: float
    warmup_ms: list[float] = field(default_factory=list)
    cores: dict = field(default_factory=dict)  # CPU s per wall s: "api", "workers" (all of them)

    @property
    def ok(self) -> list[JobSample]:
        return [s for s in self.samples if s.status == "succeeded"]

    def count(self, status: str) -> int:
        return sum(1 for s in self.samples if s.status == status)


async def _run_jobs(base_url: str, photos: list[bytes], n_jobs: int, clients: int, deadline: float,
                    poll_s: float = 0.02, coarse_until_s: float = 0.0, desc: str = "e2e") -> tuple[list[JobSample], float]:
    """n_jobs photos (cycling) over `clients` concurrent clients; each client submits one job and
    polls it to its end before taking the next. Before coarse_until_s has passed since the POST the
    poll interval is 5x poll_s (fewer GETs competing with the worker for the CPUs)."""
    todo = iter(range(n_jobs))
    samples: list[JobSample] = []
    from tqdm import tqdm

    bar = tqdm(total=n_jobs, desc=desc, unit="job", file=sys.stderr, leave=False)

    async def one(c: httpx.AsyncClient, k: int) -> JobSample:
        s = JobSample()
        data = photos[k % len(photos)]
        s.t_submit = time.time()
        t = time.perf_counter()
        try:
            r = await c.post("/v1/jobs", files={"image": (f"photo-{k}.jpg", data, "image/jpeg")})
            s.accept_ms = (time.perf_counter() - t) * 1000
            if r.status_code != 202:
                s.error = f"POST {r.status_code}: {r.text[:200]}"
                return s
            job = r.json()
            s.job_id = job["job_id"]
            while True:
                elapsed = time.perf_counter() - t
                await asyncio.sleep(poll_s * 5 if elapsed < coarse_until_s else poll_s)
                r = await c.get(f"/v1/jobs/{s.job_id}")
                if r.status_code != 200:
                    s.error = f"GET {r.status_code}: {r.text[:200]}"
                    return s
                job = r.json()
                if job["status"] in FINAL:
                    s.t_seen = time.time()
                    s.e2e_ms = (time.perf_counter() - t) * 1000
                    break
                if time.monotonic() > deadline:
                    s.status, s.error = "timeout", f"still {job['status']} at the deadline"
                    return s
        except httpx.HTTPError as exc:
            s.error = f"{type(exc).__name__}: {exc}"
            return s
        s.status = job["status"]
        s.created, s.finished = _ts(job["created_at"]), _ts(job["updated_at"])
        if job.get("result"):
            s.compute_ms = float(job["result"]["timings_ms"].get("total", float("nan")))
        if job.get("error"):
            s.error = f"{job['error'].get('code')}: {job['error'].get('message')}"
        return s

    async def client_task() -> None:
        async with httpx.AsyncClient(base_url=base_url, timeout=30.0) as c:
            for k in todo:
                if time.monotonic() > deadline:
                    samples.append(JobSample(status="timeout", error="not submitted: the run's time budget ran out"))
                    bar.update(1)
                    continue
                samples.append(await one(c, k))
                bar.update(1)

    t0 = time.perf_counter()
    try:
        await asyncio.gather(*(client_task() for _ in range(clients)))
    finally:
        bar.close()
    return samples, time.perf_counter() - t0


def end_to_end(svc: Service, photos: list[bytes], n_jobs: int, clients: int, deadline: float, warmup: bool = True,
               poll_s: float = 0.02, coarse_until_s: float = 0.0) -> E2EStats:
    warm: list[JobSample] = []
    if warmup:  # one job per worker: the first estimate() in a process is slow (lazy init)
        warm, _ = asyncio.run(_run_jobs(svc.base_url, photos, svc.workers, svc.workers, deadline, poll_s,
                                        desc=f"warm-up w={svc.workers}"))
    workers = [p.pid for p in svc.children() if "worker" in _cmdline(p)]
    before = {"api": _cpu_s(svc.proc.pid), "workers": sum(_cpu_s(p) for p in workers)}
    samples, elapsed = asyncio.run(_run_jobs(svc.base_url, photos, n_jobs, clients, deadline, poll_s, coarse_until_s,
                                             desc=f"e2e w={svc.workers} c={clients}"))
    after = {"api": _cpu_s(svc.proc.pid), "workers": sum(_cpu_s(p) for p in workers)}
    cores = {k: (after[k] - before[k]) / elapsed for k in before} if elapsed else {}
    return E2EStats(svc.workers, clients, samples, elapsed, [s.e2e_ms for s in warm], cores)


# -- 3. estimate() in process ------------------------------------------------------------------------
@dataclass
class InProcess:
    estimate_ms: dict[str, list[float]]
    overlay_ms: dict[str, list[float]]
    init_s: float
    models: int
    reload_ms: list[float] = field(default_factory=list)

    @property
    def all_estimate(self) -> list[float]:
        return [x for v in self.estimate_ms.values() for x in v]

    @property
    def all_overlay(self) -> list[float]:
        return [x for v in self.overlay_ms.values() for x in v]


def in_process(files: list[Path], data_dir: Path | None, repeats: int, deadline: float) -> InProcess:
    """Pipeline().estimate() on each photo (first call per process discarded as warm-up), and the
    worker's overlay PNG (Consumer._overlay_png) on the result."""
    from app.settings import Settings
    from workers.consumer import Consumer
    from workers.pipeline import Pipeline

    t = time.perf_counter()
    pipeline = Pipeline(settings=Settings(data_dir=data_dir) if data_dir is not None else None)
    init_s = time.perf_counter() - t
    consumer = Consumer(queue=None, pipeline=pipeline)
    est_ms: dict[str, list[float]] = {}
    ov_ms: dict[str, list[float]] = {}
    for f in files:  # warm-up: lazy init, and each photo's model registered with the renderer
        data = f.read_bytes()
        consumer._overlay_png(data, pipeline.estimate_detailed(data))
    from tqdm import tqdm

    for f in tqdm(files, desc="estimate() in process", unit="photo", file=sys.stderr, leave=False):
        data = f.read_bytes()
        for _ in range(repeats):
            if time.monotonic() > deadline and est_ms.get(f.name):
                break
            t = time.perf_counter()
            est = pipeline.estimate_detailed(data)
            est_ms.setdefault(f.name, []).append((time.perf_counter() - t) * 1000)
            t = time.perf_counter()
            consumer._overlay_png(data, est)
            ov_ms.setdefault(f.name, []).append((time.perf_counter() - t) * 1000)
    reload_ms = []
    for _ in range(5):  # the worker calls pipeline.reload() before every job
        t = time.perf_counter()
        pipeline.reload()
        reload_ms.append((time.perf_counter() - t) * 1000)
    return InProcess(est_ms, ov_ms, init_s, len(pipeline.cache.models), reload_ms)


# -- report ---------------------------------------------------------------------------------------
def _accept_analysis(st: AcceptStats, clients: int) -> list[str]:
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
        f"- The API is one uvicorn process (one event loop, one GIL). It spends {api:.2f} ms of CPU per accepted "
        f"upload, so even with a whole core to itself it could accept at most ~{1000 / api:.0f} uploads/s; it "
        f"was {st.cpu.get('api (uvicorn)', 0) / st.elapsed_s * 100:.0f}% busy in the window.",
        f"- The load generator (httpx, in this process) costs {per.get('load generator', float('nan')):.2f} ms and "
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


def _accept_section(st: AcceptStats | None, clients: int, duration_s: float, note: str | None) -> list[str]:
    out = ["## 1. Accept path (POST /v1/jobs, API only: `cadpose serve --workers 0`)", ""]
    if st is None:
        return out + [f"not measured: {note}", ""]
    lat = st.latencies_ms
    p50, p95, p99 = _pct(lat, 50), _pct(lat, 95), _pct(lat, 99)
    ok_rate = "yes" if st.rate >= ACCEPT_TARGET_PER_S else "**no**"
    ok_p99 = "yes" if p99 <= ACCEPT_TARGET_P99_MS else "**no**"
    sizes = st.upload_sizes
    out += [
        f"{clients} concurrent clients (one httpx.AsyncClient and keep-alive connection each) for "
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
    out += _accept_analysis(st, clients)
    if note:
        out += [note, ""]
    return out


def _e2e_row(st: E2EStats) -> str:
    ok = st.ok
    e2e = [s.e2e_ms for s in ok]
    rate = len(ok) / st.elapsed_s if st.elapsed_s else 0.0
    comp = [s.compute_ms for s in ok]
    return (f"| {st.workers} | {st.clients} | {len(st.samples)} | {st.count('succeeded')} | {st.count('failed')} | "
            f"{len(st.samples) - st.count('succeeded') - st.count('failed')} | {rate:.2f} | {_fmt(_pct(e2e, 50), 0)} | "
            f"{_fmt(_pct(e2e, 95), 0)} | {_fmt(_pct(comp, 50), 0)} | {_fmt(st.cores.get('workers', float('nan')), 2)} | "
            f"{_fmt(st.cores.get('api', float('nan')), 2)} | {st.elapsed_s:.1f} |")


def _e2e_section(runs: list[E2EStats], notes: list[str]) -> list[str]:
    out = ["## 2. End to end (POST /v1/jobs, then GET /v1/jobs/{id} every 20 ms until final)", "",
           f"{E2E_CLIENTS} concurrent clients; each submits a photo and polls it to its end before the next. One "
           "warm-up job per worker first (not counted: a process's first estimate() is slow).", "",
           "| workers | clients | jobs | succeeded | failed | other | jobs/s | e2e p50 (ms) | e2e p95 (ms) | "
           "worker compute p50 (ms) | worker cores busy | API cores busy | wall (s) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    out += [_e2e_row(st) for st in runs]
    out += ["", "worker compute = `result.timings_ms.total` (estimate() inside the worker); cores busy = CPU seconds "
            "per wall second of the worker processes together and of the API process."]
    if len(runs) == 2 and all(r.ok for r in runs):
        r1, r2 = (len(r.ok) / r.elapsed_s for r in runs)
        c1, c2 = (statistics.median(s.compute_ms for s in r.ok) for r in runs)
        line = f"2 workers give {r2 / r1:.2f}x the jobs/s of 1; each job's compute takes {c2 / c1:.2f}x as long"
        if r2 / r1 < 1.6:
            line += (f": one worker already keeps {runs[0].cores.get('workers', float('nan')):.2f} of the "
                     f"{os.cpu_count()} cores busy (OpenCV/torch threads), so a second one mostly competes for them.")
        out.append(line + ("" if line.endswith(".") else "."))
    if runs:
        out.append(f"With {E2E_CLIENTS} clients each waiting on its own job, latency ~ clients / throughput "
                   "(queueing behind the busy workers), not the compute time of one job.")
    warm = [f"{st.workers} worker(s): " + ", ".join(f"{x:.0f}" for x in st.warmup_ms) + " ms" for st in runs if st.warmup_ms]
    if warm:
        out += ["", "Warm-up jobs: " + "; ".join(warm) + "."]
    errs = Counter(s.error for st in runs for s in st.samples if s.error)
    if errs:
        out += ["", "| error | count |", "| --- | --- |"] + [f"| {k} | {v} |" for k, v in errs.most_common(8)]
    out.append("")
    out += notes
    return out


def _overhead_section(ip: InProcess | None, seq: E2EStats | None, notes: list[str]) -> list[str]:
    out = ["## 3. Queue overhead per job beyond estimate()", ""]
    if ip is None or seq is None or not seq.ok:
        return out + ["not measured: " + ("; ".join(notes) or "a phase did not run"), ""]
    ok = seq.ok
    est_med = statistics.median(ip.all_estimate)
    ov_med = statistics.median(ip.all_overlay)
    e2e_med = statistics.median(s.e2e_ms for s in ok)
    overhead = e2e_med - est_med
    met = "yes" if overhead <= OVERHEAD_TARGET_MS else "**no**"
    out += [f"In process: `Pipeline()` ({ip.models} models, built in {ip.init_s:.1f} s), `estimate()` median over "
            f"{len(ip.all_estimate)} runs on {len(ip.estimate_ms)} photo(s) after one warm-up call per photo. Service: "
            f"{len(ok)} sequential jobs (1 client, 1 worker, the same photos cycling), polled every 5 ms once "
            "80% of the in-process estimate time has passed (every 25 ms before).", "",
            "| photo | estimate() median (ms) | runs | worker overlay PNG median (ms) |", "| --- | --- | --- | --- |"]
    for name, v in ip.estimate_ms.items():
        out.append(f"| {name} | {statistics.median(v):.1f} | {len(v)} | {statistics.median(ip.overlay_ms[name]):.1f} |")
    out += ["", "| quantity (median over jobs) | ms | target | met |", "| --- | --- | --- | --- |",
            f"| e2e latency, 1 client, 1 worker | {e2e_med:.1f} | | |",
            f"| estimate() in process | {est_med:.1f} | | |",
            f"| **overhead = e2e - estimate()** | **{overhead:.1f}** | <= {OVERHEAD_TARGET_MS:.0f} | {met} |",
            ""]
    comp = statistics.median(s.compute_ms for s in ok)
    before = statistics.median(s.before_created_ms for s in ok)
    span = statistics.median(s.span_ms for s in ok)
    outside = statistics.median(s.span_ms - s.compute_ms for s in ok)
    after = statistics.median(s.after_finished_ms for s in ok)
    accept = statistics.median(s.accept_ms for s in ok)
    reload_med = statistics.median(ip.reload_ms) if ip.reload_ms else float("nan")
    out += ["Where the e2e time goes, from each job's record (`created_at`, the final `updated_at`, "
            "`result.timings_ms.total`; same machine clock, ms resolution):", "",
            "| segment | median (ms) |", "| --- | --- |",
            f"| client POST start -> record created (upload, multipart parse, probe) | {before:.1f} |",
            f"| record created -> final record written (queue + worker) | {span:.1f} |",
            f"| ↳ of which the worker's estimate (`timings_ms.total`) | {comp:.1f} |",
            f"| ↳ of which outside estimate (XREADGROUP pickup, start/stage records, image GET, overlay PNG) | {outside:.1f} |",
            f"| ↳ in-process overlay PNG render+encode (the worker does it per job) | {ov_med:.1f} |",
            f"| ↳ in-process `pipeline.reload()` (the worker does it per job) | "
            f"{_fmt(reload_med)} |",
            f"| ↳ left for the queue itself (outside estimate - overlay - reload: pickup, records, image GET) | "
            f"{_fmt(outside - ov_med - (reload_med if reload_med == reload_med else 0))} |",
            f"| final record written -> client saw it (finish transaction, poll interval, GET) | {after:.1f} |",
            f"| (POST /v1/jobs round trip, for reference) | {accept:.1f} |",
            f"| worker estimate - in-process estimate (compute difference) | {comp - est_med:.1f} |",
            f"| overhead net of the overlay (e2e - estimate - overlay) | {overhead - ov_med:.1f} |",
            "",
            "The overhead is mostly work the worker does per job besides estimate(): it renders and PNG-encodes "
            "the overlay (GET /v1/jobs/{id}/overlay.png) before it stores the result. The queue itself (pickup, "
            "job-record writes, the image GET, the finish transaction) is the rest of the 'outside estimate' row. "
            "The polling GETs run on the same cores as the worker, so finer polling cuts the detection delay "
            "but slows the worker's compute (the compute-difference row; in-process estimate() ran alone).",
            ""]
    out += notes
    return out


# -- the benchmark ---------------------------------------------------------------------------------
def service_bench(data_dir: Path | None = None, redis_url: str = "redis://127.0.0.1:6379/12", clients: int = 16,
                  duration_s: float = 10.0, photos_dir: Path = Path("tests/data/photos"), e2e_jobs: int = 20, *,
                  overhead_jobs: int | None = None, estimate_repeats: int = 3, budget_s: float = 225.0,
                  ready_timeout_s: float = 90.0, profile: bool | None = None, profile_s: float = 5.0) -> str:
    """Run the three phases; returns the markdown report (progress goes to stderr).

    data_dir: CADPOSE_DATA_DIR for the service and the in-process Pipeline (None: the default,
    ~/.cadpose or $CADPOSE_DATA_DIR). redis_url: a Redis DB of its own, FLUSHed before/after each
    phase. overhead_jobs: sequential jobs for phase 3 (default min(e2e_jobs, 10), at least 3).
    budget_s bounds the whole run: phases that would pass it are cut short and say so.
    profile: after the timed accept window, sample the API with py-spy during a second window of
    profile_s (None: if `py-spy` is on PATH; True: required; False: never).
    """
    t_start = _T0[0] = time.monotonic()
    deadline = t_start + budget_s
    photos_dir = Path(photos_dir)
    files = photo_files(photos_dir)
    photos = [f.read_bytes() for f in files]
    uploads = [reencode_jpeg(f) for f in files]
    overhead_jobs = overhead_jobs if overhead_jobs is not None else max(3, min(e2e_jobs, 10))
    data_dir = Path(data_dir) if data_dir is not None else None
    accept: AcceptStats | None = None
    accept_note = None
    runs: list[E2EStats] = []
    e2e_notes: list[str] = []
    seq: E2EStats | None = None
    ip: InProcess | None = None
    ov_notes: list[str] = []
    ip_est_s = 1.0
    prof: dict | None = None
    prof_note: str | None = None
    py_spy = shutil.which("py-spy") if profile is not False else None
    if profile and not py_spy:
        raise FileNotFoundError("profile=True needs py-spy on PATH (pip install py-spy; profiling only)")
    if not py_spy:
        prof_note = "py-spy is not on PATH" if profile is None else "profile=False"

    with tempfile.TemporaryDirectory(prefix="cadpose-service-bench-") as tmp:
        log_dir = Path(tmp)
        # 1. accept path
        try:
            flush_db(redis_url)
            with serve(0, redis_url, data_dir, log_dir, min(ready_timeout_s, deadline - time.monotonic())) as svc:
                _log(f"accept path: {clients} clients x {duration_s:.0f} s")
                accept = accept_path(svc, redis_url, uploads, clients, duration_s)
                _log(f"accepted {accept.rate:.1f}/s, p99 {_pct(accept.latencies_ms, 99):.1f} ms")
                if py_spy:
                    _log(f"profiling the API with py-spy for {profile_s:.0f} s")
                    try:
                        prof = profile_accept(svc, uploads, clients, profile_s, py_spy, log_dir)
                    except Exception as exc:
                        prof_note = f"py-spy failed: {type(exc).__name__}: {exc}"
        except Exception as exc:
            accept_note = f"{type(exc).__name__}: {exc}"
            _log(f"accept path failed: {accept_note}")
        finally:
            flush_db(redis_url)

        # 3a. estimate() in process (before the workers, on an idle machine)
        try:
            ip = in_process(files, data_dir, estimate_repeats, deadline - 120)
            ip_est_s = statistics.median(ip.all_estimate) / 1000
            _log(f"in-process estimate median {ip_est_s * 1000:.0f} ms")
        except Exception as exc:
            ov_notes.append(f"in-process estimate failed: {type(exc).__name__}: {exc}")

        # 2. end to end at 1 and 2 workers (3b: the sequential run at 1 worker)
        for n in (1, 2):
            if time.monotonic() > deadline - 20:
                e2e_notes.append(f"{n} worker(s): skipped, the run's time budget ({budget_s:.0f} s) ran out")
                continue
            try:
                flush_db(redis_url)
                with serve(n, redis_url, data_dir, log_dir, min(ready_timeout_s, deadline - time.monotonic())) as svc:
                    st = end_to_end(svc, photos, e2e_jobs, E2E_CLIENTS, deadline)
                    runs.append(st)
                    _log(f"{n} worker(s): {len(st.ok)}/{len(st.samples)} succeeded, {len(st.ok) / st.elapsed_s:.2f} jobs/s")
                    if n == 1:
                        seq = end_to_end(svc, photos, overhead_jobs, 1, deadline, warmup=False, poll_s=0.005,
                                         coarse_until_s=0.8 * ip_est_s)
                        _log(f"sequential: median e2e {_pct([s.e2e_ms for s in seq.ok], 50):.0f} ms")
            except Exception as exc:
                e2e_notes.append(f"{n} worker(s): {type(exc).__name__}: {exc}")
                _log(f"e2e with {n} worker(s) failed: {exc}")
            finally:
                flush_db(redis_url)

    total_s = time.monotonic() - t_start
    where = f"data dir {data_dir or 'default (' + str(_default_data_dir()) + ')'}"
    lines = ["# cadpose service benchmark", "",
             f"{os.cpu_count()} CPU cores, Redis {redis_url}, {where}, photos {', '.join(f.name for f in files)}; "
             f"total run {total_s:.0f} s.", ""]
    lines += _accept_section(accept, clients, duration_s, accept_note)
    if accept is not None:
        lines += _profile_section(prof, accept, prof_note)
    lines += _e2e_section(runs, e2e_notes)
    lines += _overhead_section(ip, seq, ov_notes)
    return "\n".join(lines).rstrip() + "\n"


def _default_data_dir() -> Path:
    from app.settings import Settings

    return Settings().data_dir


if __name__ == "__main__":
    print(service_bench())
