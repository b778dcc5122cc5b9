"""The application layer: the dispatcher starts fast and the packages keep their lanes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "numba", "matplotlib", "gymnasium", "mavsdk")


def _modules_after(code: str) -> set[str]:
    """The top-level modules a fresh interpreter has loaded after running ``code``."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, check=True
    ).stdout
    return {name.split(".")[0] for name in json.loads(out.splitlines()[-1])}


def test_transport_and_usage_error_import_nothing_heavy():
    loaded = _modules_after("import autopilot.transport, uav_errors")
    assert not loaded & {"gymnasium", "torch", "numba", "matplotlib"}, loaded
    assert "fdm" not in loaded  # fdm's __init__ registers the env (imports gymnasium)


@pytest.mark.parametrize("argv", [["--help"], ["fly", "--help"], ["sim", "--help"]])
def test_help_imports_no_heavy_module(argv):
    code = (
        "import contextlib, io\nfrom app.cli import main\n"
        f"with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    try:\n        main({argv!r})\n    except SystemExit:\n        pass"
    )
    loaded = _modules_after(code)
    assert not loaded & set(HEAVY), loaded & set(HEAVY)
    assert "numpy" not in loaded


@pytest.mark.parametrize("command", ["train", "eval", "world"])
def test_subcommand_parsers_do_not_import_torch_numba_matplotlib(command):
    code = f"from app.cli import build_parser\nbuild_parser({command!r})"
    loaded = _modules_after(code)
    assert not loaded & {"torch", "numba", "matplotlib"}, loaded


def test_help_lists_every_subcommand_and_fly_help_its_options():
    from app.cli import SUBCOMMANDS

    top = subprocess.run(
        [sys.executable, "-m", "app.cli", "--help"], capture_output=True, text=True, cwd=ROOT
    )
    assert top.returncode == 0
    for name, _, help_text in SUBCOMMANDS:
        assert name in top.stdout and help_text in top.stdout
    fly = subprocess.run(
        [sys.executable, "-m", "app.cli", "fly", "--help"], capture_output=True, text=True, cwd=ROOT
    )
    assert fly.returncode == 0 and "--mission" in fly.stdout and "--connect" in fly.stdout


def test_full_parser_builds_every_subcommand():
    from app.cli import SUBCOMMANDS, build_parser

    parser = build_parser()
    for name, _, _ in SUBCOMMANDS:
        args = parser.parse_args([name, *_minimal(name)])
        assert callable(getattr(args, "func", None)), name


def _minimal(name: str) -> list[str]:
    return {
        "train": ["--out", "x"],
        "world": ["info"],
        "eval": ["--policy", "p", "--out", "x"],
    }.get(name, [])


def test_mission_never_imports_the_vehicle():
    def imports(path: Path) -> list[str]:
        return [
            line.split()[1]
            for line in path.read_text().splitlines()
            if line.lstrip().startswith(("import ", "from "))
        ]

    offenders = [
        (p.name, name)
        for p in sorted((ROOT / "mission").glob("*.py"))
        for name in imports(p)
        if name.split(".")[0] in ("autopilot", "app")
    ]
    assert offenders == []
    names = _modules_after("import mission.fly, mission.companion, mission.policies")
    assert "autopilot" not in names and "app" not in names


def test_fdm_errors_is_the_same_class():
    import fdm.errors
    import uav_errors

    assert fdm.errors.UsageError is uav_errors.UsageError
