"""Start-up time of the command line against its floor, a bare `python -c pass`.

Each measurement is a fresh interpreter (best of --repeat), so nothing is cached in-process:
importing each command's module, `atn-data --help` and `atn-data --version`. Next to each, the
heavy modules that process loaded (torch should appear nowhere: a command imports what it runs
inside its function, so listing commands or asking for help never pays for it).

    .venv/bin/python benchmarks/cli_startup.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMMANDS = (
    "ablate",
    "curate",
    "drive",
    "evaluate",
    "import_cmd",
    "info",
    "sample",
    "simulate",
    "train",
    "view",
)
HEAVY = ("torch", "rerun", "polars", "cv2", "numpy", "h5py", "mcap", "eventlet", "socketio")
TARGET_HELP_S = 0.5  # on an idle machine
REPORT = f"\nimport json, sys; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"


def _run(code: str) -> tuple[float, list[str]]:
    """Wall time of one fresh interpreter running `code`, and the heavy modules it loaded."""
    env = {**os.environ, "COLUMNS": "80"}
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", code + REPORT], cwd=ROOT, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"{code!r} failed: {proc.stderr.strip().splitlines()[-1:]}")
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "[]"
    return wall, json.loads(last) if last.startswith("[") else []


def _best(code: str, repeat: int) -> tuple[float, list[str]]:
    runs = [_run(code) for _ in range(repeat)]
    return min(w for w, _ in runs), runs[-1][1]


def _cli(args: list[str]) -> str:
    """Code that runs the real entry point with `args`, as the console script does."""
    argv = ["atn-data", *args]
    lines = ["import sys", "from cli.app import main", f"sys.argv = {argv!r}"]
    return "\n".join([*lines, "try:", "    main()", "except SystemExit:", "    pass"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    floor, _ = _best("pass", args.repeat)
    rows = [(f"import cli.commands.{c}", f"import cli.commands.{c}") for c in COMMANDS]
    rows += [("import cli.app", "import cli.app")]
    rows += [("atn-data --help", _cli(["--help"])), ("atn-data --version", _cli(["--version"]))]
    print(f"floor: python -c pass {floor * 1000:.0f} ms (best of {args.repeat}); load {_load()}")
    print(f"{'what':<30} {'ms':>6} {'x floor':>8}  heavy modules loaded")
    measured = {}
    for name, code in rows:
        wall, heavy = measured[name] = _best(code, args.repeat)
        print(f"{name:<30} {wall * 1000:>6.0f} {wall / floor:>8.1f}  {', '.join(heavy) or '-'}")
    help_s, heavy = measured["atn-data --help"]
    verdict = "within" if help_s < TARGET_HELP_S else "over"
    torch = "torch imported" if "torch" in heavy else "torch not imported"
    print(f"atn-data --help: {help_s:.2f} s, {verdict} the {TARGET_HELP_S} s target; {torch}")


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


if __name__ == "__main__":
    main()
