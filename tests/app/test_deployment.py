"""No Docker engine runs here: check that the compose file parses and its commands exist in the CLI."""
from pathlib import Path

from app.cli import build_parser

ROOT = Path(__file__).parents[2]
import yaml  # noqa: E402  (test extra)


def test_compose_commands_exist_in_cli():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert {"redis", "api", "worker"} <= set(services)
    assert "--appendonly" in services["redis"]["command"]
    parser = build_parser()
    for name in ("api", "worker"):
        cmd = services[name]["command"]
        assert cmd[0] == "cadpose"
        parser.parse_args(cmd[1:])  # raises SystemExit on an unknown command or flag
        assert services[name]["environment"]["REDIS_URL"].startswith("redis://redis:")
    gpu = services["worker"]["deploy"]["resources"]["reservations"]["devices"][0]
    assert gpu["capabilities"] == ["gpu"]


def test_dockerfile_runs_the_cli():
    text = (ROOT / "Dockerfile").read_text()
    assert "PYOPENGL_PLATFORM=egl" in text and '"cadpose", "serve"' in text
