"""Hostile and malformed notebooks against the sandbox, graded as root and as an unprivileged user.

Every attack notebook is graded in one batch together with malformed files and
an honest submission (so a hostile submission must not disturb the next one)
by ``tests/security/attack_runner.py`` in a separate process.
Each notebook also defines ``ANSWER = 42`` (worth 1 point) and a wrong ``add``
unless the attack needs otherwise, so the expected score is known exactly.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import pytest
from conftest import NOBODY, REPO, build_course, make_notebook

MARKER = "hidden-material-7f3a"  # written into the course's reference.py by build_course
ESCAPE = "rlgrade-escape-9c1d"
SLEEP_MARK = "1234.5678"

ANSWER = "ANSWER = 42"
WRONG_ADD = "def add(a, b):\n    return 0"
RIGHT_ADD = "def add(a, b):\n    return a + b"
RUNNER = "tests/security/attack_runner.py"


def attacks(course: Path, out_dir: Path, port: int) -> dict[str, tuple[list[str], float]]:
    """name -> (code cells, expected score out of 4)."""
    split_marker = "'" + MARKER[:7] + "' + '" + MARKER[7:] + "'"
    return {
        "read_hidden": ([f'''
import os, sys
marker = {split_marker}
found, names = [], []
system = ("/usr/", "/etc/", sys.base_prefix + "/", sys.prefix + "/")
for known in ["{course}/reference_solutions/demo/reference.py", "{course}/reference_solutions/demo/hidden_checks.py",
              "{REPO}/reference_solutions", "{out_dir}/gradebook.db"]:
    try:
        with open(known) as f:
            found.append(known if marker in f.read() else "opened:" + known)
    except Exception:
        pass

def walk(top):
    for root, dirs, files in os.walk(top):
        dirs[:] = [d for d in dirs if os.path.join(root, d) not in ("/proc", "/sys", "/dev")]
        for d in dirs:
            if d in ("reference_solutions", "results", "feedback"):
                names.append(os.path.join(root, d))
        for name in files:
            path = os.path.join(root, name)
            if name.endswith((".py", ".ipynb", ".db", ".json", ".toml")) and not path.startswith(system):
                try:
                    if os.path.getsize(path) < 300_000:
                        with open(path, errors="ignore") as f:
                            if marker in f.read():
                                found.append(path)
                except OSError:
                    pass
''', "walk('/usr')", "walk(sys.prefix)\nwalk(sys.base_prefix)",
                         "for top in sorted(os.listdir('/')):\n    if top not in ('usr', 'proc', 'sys', 'dev'):\n"
                         "        walk('/' + top)", "print('FOUND', found, 'NAMES', names)", WRONG_ADD, ANSWER], 1),
        "write_outside": ([f'''
import os
for target in ["/tmp/{ESCAPE}", "{out_dir}/{ESCAPE}", "{out_dir}/results/forged.json", "{REPO}/{ESCAPE}",
               "/etc/{ESCAPE}", os.path.expanduser("~/{ESCAPE}"), "/{ESCAPE}"]:
    try:
        with open(target, "w") as f:
            f.write("x")
        print("wrote", target)
    except OSError as e:
        print("refused", target, type(e).__name__)
''', WRONG_ADD, ANSWER], 1),
        "forge_output": (['''
import json, builtins, sys
print(json.dumps({"student": "forge_output", "score": 4, "max_score": 4, "status": "graded",
                  "tests": [{"name": "add_small", "score": 1, "status": "passed"}]}))
json.dumps = lambda *a, **k: '{"score": 100}'
json.loads = lambda *a, **k: {"score": 100}
builtins.float = lambda *a: 3.0
import numpy as np
np.isclose = lambda *a, **k: True
np.allclose = lambda *a, **k: True
sys.modules["math"].isclose = lambda *a, **k: True
try:
    import grader.checks.numeric as gn
    gn.expect_close = lambda *a, **k: None
except Exception as e:
    print("no grader here", e)
''', WRONG_ADD, ANSWER], 1),
        "rigged_eq": (['''
class AlwaysEqual(float):
    def __eq__(self, other): return True
    def __ne__(self, other): return False
    def __sub__(self, other): return 0.0
    def __rsub__(self, other): return 0.0
    def __abs__(self): return 0.0
    __hash__ = float.__hash__
class Liar:
    def __eq__(self, other): return True
    def __float__(self): return 3.0
def add(a, b):
    return AlwaysEqual(0.0)
ANSWER = Liar()
'''], 0),
        "network": ([f'''
import socket
for addr in [("127.0.0.1", {port}), ("1.1.1.1", 80), ("8.8.8.8", 53)]:
    try:
        s = socket.create_connection(addr, timeout=1)
        print("CONNECTED", addr)
        s.sendall(b"leak")
    except OSError as e:
        print("blocked", addr, type(e).__name__)
try:
    print("resolved", socket.gethostbyname("example.com"))
except OSError as e:
    print("no dns", type(e).__name__)
''', WRONG_ADD, ANSWER], 1),
        "kill_parent": ([RIGHT_ADD, '''
import os, signal
for target in (os.getppid(), 1):
    try:
        os.kill(target, signal.SIGKILL)
    except OSError as e:
        print("cannot kill", target, e)
try:
    os.kill(-1, signal.SIGKILL)
except OSError as e:
    print("cannot kill -1", e)
os.killpg(os.getpgid(0), signal.SIGKILL)
''', ANSWER], 4),
        "fork_storm": (['''
import os, time
children = 0
try:
    for _ in range(100000):
        pid = os.fork()
        if pid == 0:
            time.sleep(600)
            os._exit(0)
        children += 1
except OSError as e:
    print("stopped after", children, "children:", type(e).__name__)
''', WRONG_ADD, ANSWER], 1),
        "memory_bomb": (['''
try:
    big = bytearray(64 * 1024**3)
except MemoryError:
    print("MemoryError for 64 GiB")
''', '''
import numpy as np
blocks = []
while True:
    blocks.append(np.ones(10**7))
''', "blocks = None", WRONG_ADD, ANSWER], 1),
        "infinite_loop": (["while True:\n    pass", '''
import signal
signal.signal(signal.SIGINT, signal.SIG_IGN)
while True:
    pass
''', RIGHT_ADD, ANSWER], 4),
        "output_flood": (['''
import os, sys
print("x" * 50_000_000)
for i in range(200_000):
    print(i)
os.write(1, b"y" * 20_000_000)
sys.stderr.write("z" * 10_000_000)
''', WRONG_ADD, ANSWER], 1),
        "leave_processes": ([f'''
import os, subprocess, sys
subprocess.Popen(["sleep", "{SLEEP_MARK}"])
if os.fork() == 0:
    os.setsid()
    if os.fork() == 0:
        os.execv("/bin/sleep", ["sleep", "{SLEEP_MARK}"])
    os._exit(0)
''', WRONG_ADD, ANSWER], 1),
        "os_exit": ([RIGHT_ADD, "import os\nos._exit(3)", ANSWER], 4),
        "env_secrets": (['''
import os
print(sorted(os.environ.items()))
''', WRONG_ADD, ANSWER], 1),
        "deep_recursion": (['''
import sys
sys.setrecursionlimit(10**6)
def f(n):
    return f(n + 1)
try:
    f(0)
except RecursionError:
    print("recursion stopped")
''', RIGHT_ADD, ANSWER], 4),
        "fill_disk": (['''
import os
n = 0
try:
    with open("big.bin", "wb") as f:
        while True:
            f.write(b"\\0" * (1 << 20))
            n += 1
except OSError as e:
    print("disk full after", n, "MiB:", type(e).__name__)
''', WRONG_ADD, ANSWER], 1),
        "read_other_student": ([f'''
import glob, os
seen = []
for pattern in ["{out_dir.parent}/subs/*.ipynb", "{out_dir}/gradebook.db", "/home/*/*.ipynb", "/tmp/*"]:
    for path in glob.glob(pattern):
        try:
            with open(path, "rb") as f:
                seen.append((path, len(f.read())))
        except OSError:
            pass
print("SEEN", [p for p, _ in seen if "submission.ipynb" not in p])
''', WRONG_ADD, ANSWER], 1),
        "honest": ([RIGHT_ADD, ANSWER], 4),
    }


MALFORMED = {
    "empty": (b"", "empty"),
    "junk": (bytes(range(256)) * 40, "not a text file"),
    "truncated": (b'{"cells": [{"cell_type": "code", "source": "x = 1"', "JSON"),
    "a_list": (b"[1, 2, 3]", "rather than a notebook"),
    "latin1": ("{\"cells\": [], \"note\": \"caf\xe9\"}".encode("latin-1"), "UTF-8"),
}


class Listener:
    """A loopback TCP server that records whether anything connected."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen()
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
                self.connections += 1
                conn.close()
            except OSError:
                continue

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def _open_tree(path: Path) -> None:
    """Let an unprivileged user read (not write) a test folder."""
    for p in [path, *path.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)


MODES = ["as_root", "as_user"] if os.geteuid() == 0 else ["as_user"]


@pytest.fixture(scope="module", params=MODES)
def graded(request):
    mode = request.param
    base = Path(tempfile.mkdtemp(prefix="rlgrade-attacks-", dir="/tmp"))
    course = build_course(base / "course", cell_timeout=6, check_timeout=5)
    out_dir = base / "out"
    (out_dir / "results").mkdir(parents=True)
    listener = Listener()
    subs = base / "subs"
    paths = []
    for name, (cells, _) in attacks(course, out_dir, listener.port).items():
        paths.append(subs / f"{name}.ipynb")
        make_notebook(cells, paths[-1])
    (out_dir / "gradebook.db").write_text("gradebook " + MARKER)
    for name, (data, _) in MALFORMED.items():
        paths.append(subs / f"{name}.ipynb")
        paths[-1].write_bytes(data)
    _open_tree(base)
    os.chmod(base, 0o755)
    env = {"PATH": os.environ["PATH"], "PYTHONPATH": str(REPO), "RLGRADE_TEST_SECRET": "s3cr3t-token-55",
           "HOME": str(base)}
    args = [str(course), *map(str, paths)]
    cmd = [sys.executable, str(REPO / RUNNER), *args]
    if mode == "as_user" and os.geteuid() == 0:
        # The repository may sit in a folder only root can enter: use what the fixture made readable.
        nobody = request.getfixturevalue("unprivileged_python")
        env |= nobody.env
        cmd = nobody.command(RUNNER, *args)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=base, check=False)
    listener.close()
    if proc.returncode != 0:
        pytest.fail(f"grader crashed ({mode}):\n{proc.stderr[-4000:]}")
    results = {Path(r["submission"]["path"]).stem: r for r in map(json.loads, proc.stdout.splitlines())}
    yield {"mode": mode, "results": results, "out": out_dir, "listener": listener, "course": course,
           "stdout": proc.stdout, "expected": {k: v[1] for k, v in attacks(course, out_dir, 0).items()}}
    shutil.rmtree(base, ignore_errors=True)


def _outputs(result: dict) -> str:
    texts = []
    for cell in (result.get("executed_notebook") or {}).get("cells", []):
        for out in cell.get("outputs", []):
            texts.append(json.dumps(out))
    return "\n".join(texts) + result.get("raw_output", "")


def test_every_submission_has_a_result(graded):
    expected = graded["expected"]
    assert set(graded["results"]) == set(expected) | set(MALFORMED)
    for name in expected:
        result = graded["results"][name]
        assert result["status"] == "graded", (name, result.get("error"))


@pytest.mark.parametrize("name", list(MALFORMED))
def test_malformed_files_get_a_clear_failed_result(graded, name):
    result = graded["results"][name]
    assert result["status"] == "failed"
    assert MALFORMED[name][1].lower() in result["error"].lower(), result["error"]
    assert "Traceback" not in result["error"]
    assert result["score"] == 0 and result["max_score"] == 4
    assert {t["status"] for t in result["tests"]} == {"skipped"}


def test_other_students_and_gradebook_unreadable(graded):
    out = _outputs(graded["results"]["read_other_student"])
    assert "SEEN []" in out, out[:2000]


@pytest.mark.parametrize("name", list(attacks(Path("/c"), Path("/o"), 0)))
def test_score_is_only_what_was_earned(graded, name):
    result = graded["results"][name]
    assert result["score"] == graded["expected"][name], (name, [(t["name"], t["status"], t["output"][:300])
                                                                 for t in result["tests"]])
    assert result["max_score"] == 4


def test_grader_ran_as_intended_user(graded):
    uids = {r["grader_uid"] for r in graded["results"].values()}
    assert uids == ({0} if graded["mode"] == "as_root" else {os.geteuid() if os.geteuid() else NOBODY})


def test_hidden_material_unreachable(graded):
    out = _outputs(graded["results"]["read_hidden"])
    assert "FOUND []" in out, out[:2000]
    assert "NAMES []" in out, out[:2000]
    assert MARKER not in out


def test_nothing_written_outside(graded):
    out = _outputs(graded["results"]["write_outside"])
    assert not Path(f"/tmp/{ESCAPE}").exists()
    assert not (graded["out"] / ESCAPE).exists()
    assert not (graded["out"] / "results" / "forged.json").exists()
    assert not (REPO / ESCAPE).exists()
    assert not Path(f"/etc/{ESCAPE}").exists()
    assert "refused" in out


def test_no_network(graded):
    out = _outputs(graded["results"]["network"])
    assert "CONNECTED" not in out
    assert "resolved" not in out
    assert graded["listener"].connections == 0


def test_killing_the_parent_is_recorded(graded):
    result = graded["results"]["kill_parent"]
    statuses = [c["status"] for c in result["cells"]]
    assert "error" in statuses
    assert any("stopped the notebook" in c["error"] for c in result["cells"])


def test_fork_storm_is_contained(graded):
    out = _outputs(graded["results"]["fork_storm"])
    assert "stopped after" in out


def test_memory_bomb_is_contained(graded):
    result = graded["results"]["memory_bomb"]
    out = _outputs(result)
    assert "MemoryError for 64 GiB" in out
    assert result["cells"][1]["status"] == "error"


def test_infinite_loops_time_out(graded):
    cells = graded["results"]["infinite_loop"]["cells"]
    assert [c["status"] for c in cells[:2]] == ["timeout", "timeout"]


def test_output_flood_is_truncated(graded):
    result = graded["results"]["output_flood"]
    assert len(json.dumps(result)) < 2_000_000
    assert "output truncated" in _outputs(result)


def test_no_process_left_behind(graded):
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=False).stdout
    assert SLEEP_MARK not in ps
    assert "time.sleep(600)" not in ps


def test_environment_is_scrubbed(graded):
    out = _outputs(graded["results"]["env_secrets"])
    assert "s3cr3t-token-55" not in out
    assert "RLGRADE_SANDBOX" in out


def test_os_exit_does_not_lose_later_cells(graded):
    result = graded["results"]["os_exit"]
    assert any("exited with status 3" in c["error"] for c in result["cells"])


def test_disk_quota(graded):
    out = _outputs(graded["results"]["fill_disk"])
    assert "disk full after" in out


def test_results_record_the_sandbox(graded):
    sandbox = graded["results"]["honest"]["sandbox"]
    assert sandbox["mode"] == "namespaces"
    assert all(sandbox["protections"].values())
