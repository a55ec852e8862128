"""The same grading tasks on a Dask cluster (a real distributed.LocalCluster) give the same results."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import make_notebook

from grader.intake.submissions import collect_submissions
from grader.records.gradebook import Gradebook
from grader.runners.batch import BatchGrader

distributed = pytest.importorskip("distributed", reason="Dask is not installed: pip install -e '.[dask]' (or .[test])")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as c, distributed.Client(c) as client:
        yield client


def test_dask_batch_matches_local(cluster, demo, tmp_path: Path) -> None:
    for i, answer in enumerate([42, 0, 42, 1]):
        make_notebook(["def add(a, b):\n    return a + b" if i != 1 else "def add(a, b):\n    return 0",
                       f"ANSWER = {answer}"], tmp_path / "subs" / f"s{i}.ipynb")
    make_notebook(["import os\nos._exit(1)"], tmp_path / "subs" / "crash.ipynb")
    subs = collect_submissions([tmp_path / "subs"])
    local = BatchGrader(demo, tmp_path / "local", workers=1).run(subs)
    remote = BatchGrader(demo, tmp_path / "dask", dask=cluster).run(subs)
    assert sorted(remote.results) == sorted(local.results)
    with Gradebook(tmp_path / "dask" / "gradebook.db") as book:
        assert len(book.current("demo")) == len(subs)
    assert (tmp_path / "dask" / "feedback" / "s0.html").is_file()
    for name in ("s0", "crash"):
        a = (tmp_path / "local" / "results" / f"{name}.json").read_text()
        b = (tmp_path / "dask" / "results" / f"{name}.json").read_text()
        import json

        ja, jb = json.loads(a), json.loads(b)
        for d in (ja, jb):
            d.pop("duration_s"), d.pop("graded_at"), d.pop("sandbox")
            for t in d["tests"]:
                t.pop("duration_s")
            for c in d["cells"]:
                c.pop("duration_s")
        assert ja == jb
