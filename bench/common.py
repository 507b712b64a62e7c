"""Shared benchmark plumbing: machine facts and writing results as JSON under bench/results/."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
REPO = RESULTS.parent.parent


def machine() -> dict:
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def write_result(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"benchmark": name, "machine": machine(), **data}, indent=2))
    print(f"wrote {path}")
    return path


@contextmanager
def worktree(rev: str):
    """Commit ``rev`` checked out in a temporary git worktree (a benchmark's "before"), removed after."""
    with tempfile.TemporaryDirectory(prefix="qam-bench-baseline-") as tmp:
        work = Path(tmp) / "tree"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(work), rev], check=True,
                       capture_output=True)
        try:
            yield work
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(work)], capture_output=True)
