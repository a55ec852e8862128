"""Killing the grader with SIGKILL mid-batch and running it again loses and duplicates nothing."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO, make_notebook

N = 6


def _rlgrade(*args: str) -> list[str]:
    return [sys.executable, "-m", "grader", *args]


def test_sigkill_mid_batch_then_resume(course_dir: Path, tmp_path: Path) -> None:
    subs = tmp_path / "subs"
    mark = f"300.{os.getpid()}"  # unique to this run: other test sessions may sleep too
    for i in range(N):
        make_notebook([f"import time, subprocess\nsubprocess.Popen(['sleep', '{mark}'])\ntime.sleep(1.5)",
                       "def add(a, b):\n    return a + b", f"ANSWER = {42 if i % 2 == 0 else 0}"],
                      subs / f"student{i}.ipynb")
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = _rlgrade("--course", str(course_dir), "grade", "demo", str(subs), "--out", str(out), "--workers", "1")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    db = out / "gradebook.db"
    deadline = time.monotonic() + 120
    recorded = 0
    while time.monotonic() < deadline:
        if db.exists():
            try:
                with sqlite3.connect(db, timeout=1) as conn:
                    recorded = conn.execute("SELECT COUNT(*) FROM submissions").fetchone()[0]
            except sqlite3.Error:
                recorded = 0
            if recorded >= 2:
                break
        time.sleep(0.05)
    assert recorded >= 2, "the batch never got going"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    proc.stderr.close()
    # The sandboxes die with the grader (parent-death signal down the whole chain).
    time.sleep(1.0)
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=False).stdout
    assert mark not in ps

    with sqlite3.connect(db) as conn:
        before = conn.execute("SELECT COUNT(*) FROM submissions").fetchone()[0]
    assert 2 <= before < N

    second = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)
    assert second.returncode == 0, second.stderr
    assert f"{before} submission(s) already graded earlier were skipped" in second.stdout.replace("\n", " ")

    with sqlite3.connect(db) as conn:
        rows = conn.execute("SELECT student, COUNT(*) FROM submissions GROUP BY student").fetchall()
    assert sorted(rows) == [(f"student{i}", 1) for i in range(N)]
    for i in range(N):
        data = json.loads((out / "results" / f"student{i}.json").read_text())
        assert data["score"] == (4 if i % 2 == 0 else 3)
        assert (out / "feedback" / f"student{i}.html").is_file()
    lines = (out / "grades.csv").read_text().strip().splitlines()
    assert len(lines) == N + 1
    # No half-written files were left behind.
    assert not list(out.rglob("*.tmp"))
