"""The [service] benchmark: the API's accept path, end-to-end jobs through the queue, and the
queue's overhead per job beyond `Pipeline.estimate()`.

1. **Accept path** (workers/bench/service_accept.py) -- `cadpose serve --workers 0` (API only,
   REDIS_URL set), `clients` concurrent keep-alive uploaders POST ~200 KB JPEGs to /v1/jobs for
   `duration_s`: accepted uploads/s, latency percentiles, errors, the CPU each process used.
2. **End to end** at 1 and 2 local workers: `e2e_jobs` photos, 4 concurrent clients, each job
   polled until final: jobs/s, latency percentiles, succeeded/failed.
3. **Queue overhead**: sequential single-client jobs at 1 worker through POST /v1/estimate (woken
   by the worker's pub/sub notice). Per job, the record's timestamps minus the worker's own
   `timings_ms.total` give the queue's share; the client's round trip minus it adds the upload.
   Then the overlay, drawn on request by the worker, first and cached fetch.

    python -c "from workers.bench.service_bench import service_bench; print(service_bench())"

Every phase FLUSHes the Redis DB of `redis_url` before and after it (use a DB of its own:
the default is DB 12). Subprocesses are stopped with SIGTERM, then SIGKILL of their process group,
whatever happens; the whole run is bounded by `budget_s`.
"""
from __future__ import annotations

import asyncio
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from workers.bench.service_accept import AcceptStats, _accept_section, _profile_section, accept_path, profile_accept
from workers.bench.service_procs import (FINAL, OVERHEAD_TARGET_MS, Service, _T0, _cmdline, _cpu_s, _default_data_dir,
                                         _fmt, _log, _pct, _ts, flush_db, jpeg_variant, photo_files, reencode_jpeg,
                                         serve)

E2E_CLIENTS = 4
__all__ = ["service_bench", "jpeg_variant", "reencode_jpeg"]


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
    before = {"api": svc.api_cpu_s(), "workers": sum(_cpu_s(p) for p in workers)}
    samples, elapsed = asyncio.run(_run_jobs(svc.base_url, photos, n_jobs, clients, deadline, poll_s, coarse_until_s,
                                             desc=f"e2e w={svc.workers} c={clients}"))
    after = {"api": svc.api_cpu_s(), "workers": sum(_cpu_s(p) for p in workers)}
    cores = {k: (after[k] - before[k]) / elapsed for k in before} if elapsed else {}
    return E2EStats(svc.workers, clients, samples, elapsed, [s.e2e_ms for s in warm], cores)



# -- 3. queue overhead -------------------------------------------------------------------------------
def sequential_jobs(svc: Service, photos: list[bytes], n_jobs: int, deadline: float) -> list[JobSample]:
    """n_jobs one after the other through POST /v1/estimate (1 client): no poll interval in the
    measurement, the API answers when the worker's 'done' notice arrives."""
    out = []
    with httpx.Client(base_url=svc.base_url, timeout=60.0) as c:
        for k in range(n_jobs):
            if time.monotonic() > deadline:
                break
            s = JobSample()
            s.t_submit = time.time()
            t = time.perf_counter()
            r = c.post("/v1/estimate", params={"timeout_s": 50},
                       files={"image": (f"photo-{k}.jpg", photos[k % len(photos)], "image/jpeg")})
            s.e2e_ms = (time.perf_counter() - t) * 1000
            s.t_seen = time.time()
            job = r.json()
            if r.status_code != 200:
                s.error = f"POST {r.status_code}: {r.text[:200]}"
                out.append(s)
                continue
            s.job_id, s.status = job["job_id"], job["status"]
            s.created, s.finished = _ts(job["created_at"]), _ts(job["updated_at"])
            if job.get("result"):
                s.compute_ms = float(job["result"]["timings_ms"].get("total", float("nan")))
            out.append(s)
    return out


@dataclass
class OverlayTiming:
    first_ms: list[float] = field(default_factory=list)  # drawn by the worker on request
    cached_ms: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def overlay_fetches(svc: Service, samples: list[JobSample], n: int = 3) -> OverlayTiming:
    st = OverlayTiming()
    with httpx.Client(base_url=svc.base_url, timeout=60.0) as c:
        for s in [s for s in samples if s.status == "succeeded"][-n:]:
            for bucket in (st.first_ms, st.cached_ms):
                t = time.perf_counter()
                r = c.get(f"/v1/jobs/{s.job_id}/overlay.png")
                if r.status_code == 200 and r.content[:4] == b"\x89PNG":
                    bucket.append((time.perf_counter() - t) * 1000)
                else:
                    st.errors.append(f"{r.status_code}: {r.text[:120]}")
    return st


@dataclass
class InProcess:
    estimate_ms: dict[str, list[float]]
    init_s: float
    models: int

    @property
    def all_estimate(self) -> list[float]:
        return [x for v in self.estimate_ms.values() for x in v]


def in_process(files: list[Path], data_dir: Path | None, repeats: int, deadline: float) -> InProcess:
    """Pipeline().estimate() on each photo alone on the machine (first call per photo discarded)."""
    from app.settings import Settings
    from workers.pipeline import Pipeline

    t = time.perf_counter()
    pipeline = Pipeline(settings=Settings(data_dir=data_dir) if data_dir is not None else None)
    init_s = time.perf_counter() - t
    est_ms: dict[str, list[float]] = {}
    for f in files:  # warm-up: lazy init
        pipeline.estimate(f.read_bytes())
    from tqdm import tqdm

    for f in tqdm(files, desc="estimate() in process", unit="photo", file=sys.stderr, leave=False):
        data = f.read_bytes()
        for _ in range(repeats):
            if time.monotonic() > deadline and est_ms.get(f.name):
                break
            t = time.perf_counter()
            pipeline.estimate(data)
            est_ms.setdefault(f.name, []).append((time.perf_counter() - t) * 1000)
    return InProcess(est_ms, init_s, len(pipeline.cache.models))


# -- report ---------------------------------------------------------------------------------------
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


def _overhead_section(ip: InProcess | None, seq: list[JobSample], ov: OverlayTiming | None,
                      notes: list[str]) -> list[str]:
    out = ["## 3. Queue overhead per job beyond estimate()", ""]
    ok = [s for s in seq if s.status == "succeeded" and s.compute_ms == s.compute_ms]
    if not ok:
        return out + ["not measured: " + ("; ".join(notes) or "no sequential job succeeded"), ""]
    queue = [s.span_ms - s.compute_ms for s in ok]
    client = [s.e2e_ms - s.compute_ms for s in ok]
    q50 = statistics.median(queue)
    met = "yes" if q50 <= OVERHEAD_TARGET_MS else "**no**"
    out += [f"{len(ok)} sequential jobs, 1 client, 1 worker, the photos cycling, each through POST /v1/estimate "
            "(the API answers when the worker publishes the job's end: no poll interval). Per job, "
            "`estimate()` is the worker's own `timings_ms.total` for that job; the job record's `created_at` "
            "(enqueued) and final `updated_at` (result stored) are server timestamps (ms resolution).", "",
            "| quantity per job | median (ms) | p90 (ms) | target | met |", "| --- | --- | --- | --- | --- |",
            f"| estimate() in the worker (`timings_ms.total`) | {statistics.median(s.compute_ms for s in ok):.1f} | "
            f"{_pct([s.compute_ms for s in ok], 90):.1f} | | |",
            f"| **queue overhead**: enqueued -> result stored, minus estimate() (pickup, job records, stage "
            f"updates, image GET, finish transaction) | **{q50:.1f}** | {_pct(queue, 90):.1f} | "
            f"<= {OVERHEAD_TARGET_MS:.0f} | {met} |",
            f"| client round trip minus estimate() (adds the ~200 KB upload, multipart parse, probe, the "
            f"wake-up and the response) | {statistics.median(client):.1f} | {_pct(client, 90):.1f} | | |",
            f"| ↳ client POST start -> record created | {statistics.median(s.before_created_ms for s in ok):.1f} | | | |",
            f"| ↳ result stored -> client has the response | {statistics.median(s.after_finished_ms for s in ok):.1f} | | | |",
            ""]
    if ip is not None and ip.all_estimate:
        est = statistics.median(ip.all_estimate)
        comp = statistics.median(s.compute_ms for s in ok)
        out += [f"For reference, `estimate()` in a process of its own (`Pipeline()` with {ip.models} models built in "
                f"{ip.init_s:.1f} s; {len(ip.all_estimate)} runs after a warm-up): median {est:.1f} ms, "
                f"{comp - est:+.1f} ms from the worker's (the API and the client share the 2 cores during jobs).", ""]
    if ov is not None:
        out += ["Overlay (GET /v1/jobs/{id}/overlay.png after the job; drawn by the worker on the first request, "
                "off the job's path, then kept): "
                f"first fetch median {_fmt(_pct(ov.first_ms, 50), 0)} ms, cached fetch median "
                f"{_fmt(_pct(ov.cached_ms, 50), 1)} ms ({len(ov.first_ms)} jobs)"
                + (f"; errors: {'; '.join(ov.errors[:3])}" if ov.errors else "") + ".", ""]
    out += notes
    return out


# -- the benchmark ---------------------------------------------------------------------------------
def service_bench(data_dir: Path | None = None, redis_url: str = "redis://127.0.0.1:6379/12", clients: int = 16,
                  duration_s: float = 10.0, photos_dir: Path = Path("tests/data/photos"), e2e_jobs: int = 20, *,
                  overhead_jobs: int | None = None, estimate_repeats: int = 3, budget_s: float = 225.0,
                  ready_timeout_s: float = 90.0, profile: bool | None = None, profile_s: float = 5.0,
                  api_workers: int = 2) -> str:
    """Run the three phases; returns the markdown report (progress goes to stderr).

    data_dir: CADPOSE_DATA_DIR for the service and the in-process Pipeline (None: the default,
    ~/.cadpose or $CADPOSE_DATA_DIR). redis_url: a Redis DB of its own, FLUSHed before/after each
    phase. overhead_jobs: sequential jobs for phase 3 (default min(e2e_jobs, 10), at least 3).
    budget_s bounds the whole run: phases that would pass it are cut short and say so.
    api_workers: `cadpose serve --api-workers` (uvicorn processes; one uses one core).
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
    seq: list[JobSample] = []
    ov: OverlayTiming | None = None
    ip: InProcess | None = None
    ov_notes: list[str] = []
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
            with serve(0, redis_url, data_dir, log_dir, min(ready_timeout_s, deadline - time.monotonic()),
                       api_workers) as svc:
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
            _log(f"in-process estimate median {statistics.median(ip.all_estimate):.0f} ms")
        except Exception as exc:
            ov_notes.append(f"in-process estimate failed: {type(exc).__name__}: {exc}")

        # 2. end to end at 1 and 2 workers (3b: the sequential run at 1 worker)
        for n in (1, 2):
            if time.monotonic() > deadline - 20:
                e2e_notes.append(f"{n} worker(s): skipped, the run's time budget ({budget_s:.0f} s) ran out")
                continue
            try:
                flush_db(redis_url)
                with serve(n, redis_url, data_dir, log_dir, min(ready_timeout_s, deadline - time.monotonic()),
                           api_workers) as svc:
                    st = end_to_end(svc, photos, e2e_jobs, E2E_CLIENTS, deadline)
                    runs.append(st)
                    _log(f"{n} worker(s): {len(st.ok)}/{len(st.samples)} succeeded, {len(st.ok) / st.elapsed_s:.2f} jobs/s")
                    if n == 1:
                        seq = sequential_jobs(svc, photos, overhead_jobs, deadline)
                        _log(f"sequential: median e2e {_pct([s.e2e_ms for s in seq], 50):.0f} ms")
                        ov = overlay_fetches(svc, seq)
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
    lines += _accept_section(accept, clients, duration_s, accept_note, api_workers)
    if accept is not None:
        lines += _profile_section(prof, accept, prof_note)
    lines += _e2e_section(runs, e2e_notes)
    lines += _overhead_section(ip, seq, ov, ov_notes)
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    print(service_bench())

