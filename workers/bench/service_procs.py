"""The [service] benchmark's plumbing: the service as a subprocess (`cadpose serve`), the
uploads it is sent, CPU accounting and small formatting helpers (workers/bench/service_bench.py)."""
from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np

FINAL = {"succeeded", "failed", "cancelled"}  # job statuses
ACCEPT_TARGET_PER_S = 300.0
ACCEPT_TARGET_P99_MS = 50.0
OVERHEAD_TARGET_MS = 5.0
TARGET_UPLOAD_BYTES = 200_000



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

    def api_cpu_s(self) -> float:
        """CPU seconds of the API: the serve process and its uvicorn worker processes, if any."""
        api = [p.pid for p in self.children() if not any(w in " ".join(_cmdline(p)) for w in ("worker", "cache"))]
        return _cpu_s(self.proc.pid) + sum(_cpu_s(pid) for pid in api)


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
def serve(workers: int, redis_url: str, data_dir: Path | None, log_dir: Path, ready_timeout_s: float,
          api_workers: int = 1):
    """`cadpose serve --port <free> --workers N --api-workers M`; yields a Service once /healthz answers (and, with
    workers, /readyz is ready with N workers); always stopped on exit."""
    port = free_port()
    env = dict(os.environ, REDIS_URL=redis_url, PYTHONUNBUFFERED="1")
    if data_dir is not None:
        env["CADPOSE_DATA_DIR"] = str(data_dir)
    log_path = log_dir / f"serve-w{workers}-{port}.log"
    logf = open(log_path, "wb")
    cmd = _cadpose_cmd() + ["serve", "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers),
                            "--api-workers", str(api_workers)]
    _log(f"starting {' '.join(cmd[-9:])} (log {log_path})")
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


def _default_data_dir() -> Path:
    from app.settings import Settings

    return Settings().data_dir
