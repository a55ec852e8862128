"""Tests for grader/intake/downloads.py: plain inputs, LMS exports built in the test, and hostile zips."""

from __future__ import annotations

import os
import stat
import zipfile
from pathlib import Path, PurePosixPath

import nbformat
import pytest
from conftest import make_zip, nb_bytes, submit_zip

from grader.core.errors import UsageError
from grader.intake.archives import safe_extract
from grader.intake.downloads import collect, detect_format
from grader.intake.yaml_subset import parse_yaml_subset

GRADESCOPE_METADATA = """\
---
submission_1001:
  :submitters:
  - :name: Jane Smith
    :sid: '12345'
    :email: jane@uni.edu
  :created_at: 2025-03-07 23:10:00.123456789 -0800
  :score: 3.0
  :status: processed
  :results: !ruby/hash:ActiveSupport::HashWithIndifferentAccess
    score: 3.0
    tests:
    - name: q1
      output: "multi-line output\\n
        with: colons and - dashes"
      score: 3.0
  :history: []
submission_1000:
  :submitters:
  - :name: Jane Smith
    :sid: '12345'
    :email: jane@uni.edu
  :created_at: 2025-03-08 09:00:00.000000000 -0800
  :history: []
submission_1002:
  :submitters:
  - :name: Pair One
    :sid: ''
    :email: one@uni.edu
  - :name: "Pair \\"Two\\""
    :sid: '777'
  :created_at: !ruby/object:ActiveSupport::TimeWithZone
    utc: 2025-03-06 12:00:00.000000000 Z
    zone: !ruby/object:ActiveSupport::TimeZone
      name: Etc/UTC
    time: 2025-03-06 12:00:00.000000000 Z
"""


def info(name: str, when: tuple[int, ...] = (2025, 3, 1, 12, 0, 0), mode: int | None = None) -> zipfile.ZipInfo:
    zi = zipfile.ZipInfo(name, date_time=when)
    if mode is not None:
        zi.external_attr = mode << 16
    return zi


def by_student(subs):
    out: dict[str, list] = {}
    for s in subs:
        out.setdefault(s.student, []).append(s)
    return out


# -- plain inputs -------------------------------------------------------------------


def test_single_notebooks_and_folders_are_plain(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "ana.ipynb").write_bytes(nb_bytes())
    (tmp_path / "in" / ".ipynb_checkpoints").mkdir()
    (tmp_path / "in" / ".ipynb_checkpoints" / "ana-checkpoint.ipynb").write_bytes(nb_bytes())
    single = tmp_path / "Émile Zoé.ipynb"
    single.write_bytes(nb_bytes("y = 2"))
    subs = collect([tmp_path / "in", single], tmp_path / "work")
    assert [(s.student, s.path.name, s.meta["lms"], s.meta["superseded"]) for s in subs] == [
        ("ana", "ana.ipynb", "plain", False), ("Emile_Zoe", "Émile Zoé.ipynb", "plain", False)]
    assert all(len(s.sha256) == 64 and s.submitted_at is None for s in subs)
    assert not (tmp_path / "work").exists()  # nothing to extract


def test_plain_zip_is_extracted_into_work_dir(tmp_path):
    archive = make_zip(tmp_path / "hw1.zip", {"hw1/ana.ipynb": nb_bytes(), "hw1/ben.ipynb": nb_bytes("z = 3"),
                                              "__MACOSX/hw1/._ana.ipynb": b"junk", "hw1/.DS_Store": b"junk",
                                              "hw1/notes.txt": b"not a notebook"})
    subs = collect([archive], tmp_path / "work")
    assert [s.student for s in subs] == ["ana", "ben"]
    assert all(s.path.is_relative_to(tmp_path / "work") for s in subs)
    assert not list((tmp_path / "work").rglob("__MACOSX"))
    assert not list((tmp_path / "work").rglob(".DS_Store"))


def test_running_again_replaces_the_earlier_extraction(tmp_path):
    archive = make_zip(tmp_path / "hw1.zip", {"ana.ipynb": nb_bytes()})
    first = collect([archive], tmp_path / "work")
    (first[0].path.parent / "stale.ipynb").write_bytes(nb_bytes())
    second = collect([archive], tmp_path / "work")
    assert [s.student for s in second] == ["ana"]
    assert first[0].sha256 == second[0].sha256


def test_a_folder_not_made_by_intake_is_never_deleted(tmp_path):
    archive = make_zip(tmp_path / "hw1.zip", {"ana.ipynb": nb_bytes()})
    mine = tmp_path / "work" / "hw1"
    mine.mkdir(parents=True)
    (mine / "precious.txt").write_text("keep me")
    subs = collect([archive], tmp_path / "work")
    assert (mine / "precious.txt").read_text() == "keep me"
    assert subs[0].path.parent.name == "hw1-2"


def test_missing_path_and_unknown_format_are_usage_errors(tmp_path):
    with pytest.raises(UsageError, match="no such file or folder"):
        collect([tmp_path / "nope"], tmp_path / "work")
    with pytest.raises(UsageError, match="did you mean 'canvas'"):
        collect([tmp_path], tmp_path / "work", lms="canvs")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UsageError, match="no notebooks to grade"):
        collect([tmp_path / "empty"], tmp_path / "work")


# -- Canvas ---------------------------------------------------------------------------


def canvas_zip(path: Path) -> Path:
    return make_zip(path, [
        (info("smithjane_12345_900001_hw1.ipynb"), nb_bytes("a = 1")),
        (info("smithjane_12345_900010_hw1-1.ipynb"), nb_bytes("a = 2")),  # resubmitted: Canvas adds -1
        (info("doe_john_LATE_22222_900002_hw1.ipynb"), nb_bytes("b = 1")),
        (info("doe_john_LATE_22222_900003_hw1.pdf"), b"%PDF-1.4 export"),
        (info("zoeemile_33333_900004_report.pdf"), b"%PDF-1.4 only a pdf"),
        (info("__MACOSX/._smithjane_12345_900001_hw1.ipynb"), b"junk"),
    ])


def test_canvas_export(tmp_path):
    subs = collect([canvas_zip(tmp_path / "submissions.zip")], tmp_path / "work")
    students = by_student(subs)
    assert sorted(students) == ["12345", "22222", "33333"]
    jane = students["12345"]
    assert [s.meta["submission_id"] for s in jane] == [900001, 900010]
    assert [s.meta["superseded"] for s in jane] == [True, False]
    assert [s.meta["attempt"] for s in jane] == [1, 2]
    assert jane[-1].path.name.endswith("hw1-1.ipynb")
    assert jane[0].meta["name"] == "smithjane" and jane[0].meta["lms"] == "canvas"
    assert all(s.submitted_at is None for s in subs)
    (john,) = students["22222"]
    assert john.meta["late"] is True and john.meta["name"] == "doe_john"
    assert john.path.suffix == ".ipynb"
    assert [Path(f).name for f in john.meta["ignored_files"]] == ["doe_john_LATE_22222_900003_hw1.pdf"]
    (emile,) = students["33333"]
    assert emile.path.suffix == ".pdf" and "no .ipynb" in emile.meta["note"]  # graded as "not a notebook"
    assert students["12345"][0].meta["late"] is False


def test_canvas_folder_is_detected_too(tmp_path):
    folder = tmp_path / "unzipped" / "submissions"
    folder.mkdir(parents=True)
    (folder / "smithjane_12345_900001_hw1.ipynb").write_bytes(nb_bytes())
    (folder / "submissions.zip").write_bytes(b"PK\x05\x06" + b"\0" * 18)  # the TA's own download, unzipped beside
    (folder / "README.txt").write_text("grading notes")
    subs = collect([tmp_path / "unzipped"], tmp_path / "work")
    assert [(s.student, s.meta["lms"]) for s in subs] == [("12345", "canvas")]


def test_wrapping_folders_are_stepped_into(tmp_path):
    archive = make_zip(tmp_path / "download.zip", {
        "download/Jane Smith_101_assignsubmission_file_/hw1.ipynb": nb_bytes()})
    assert [(s.student, s.meta["lms"]) for s in collect([archive], tmp_path / "work")] == [("101", "moodle")]
    single = make_zip(tmp_path / "single.zip", {"Jane Smith_101_assignsubmission_file_/hw1.ipynb": nb_bytes()})
    assert [s.student for s in collect([single], tmp_path / "work")] == ["101"]


def test_canvas_prefers_the_expected_notebook_name(tmp_path):
    archive = make_zip(tmp_path / "submissions.zip", {
        "smithjane_12345_900001_hw1.ipynb": nb_bytes("a = 1"),
        "smithjane_12345_900002_scratch.ipynb": nb_bytes("scratch = 1"),
    })
    subs = collect([archive], tmp_path / "work", notebook_name="hw1.ipynb")
    (jane,) = subs
    assert jane.path.name.endswith("_hw1.ipynb") and not jane.meta["superseded"]
    assert [Path(f).name for f in jane.meta["ignored_files"]] == ["smithjane_12345_900002_scratch.ipynb"]
    both = collect([archive], tmp_path / "work")
    assert [s.path.name.split("_")[-1] for s in both] == ["hw1.ipynb", "scratch.ipynb"]


def test_named_format_that_does_not_match_is_refused(tmp_path):
    archive = make_zip(tmp_path / "hw1.zip", {"ana.ipynb": nb_bytes(), "smithjane_1_2_hw1.ipynb": nb_bytes()})
    with pytest.raises(UsageError, match="is not a canvas export: 1 file"):
        collect([archive], tmp_path / "work", lms="canvas")
    with pytest.raises(UsageError, match="is not a moodle export: 2 file"):
        collect([archive], tmp_path / "work", lms="moodle")
    assert {s.meta["lms"] for s in collect([archive], tmp_path / "work")} == {"plain"}
    with pytest.raises(UsageError, match="not a Gradescope export"):
        collect([archive], tmp_path / "work", lms="gradescope")


def test_a_single_canvas_file_with_a_named_format(tmp_path):
    f = tmp_path / "smithjane_LATE_12345_900001_hw1.ipynb"
    f.write_bytes(nb_bytes())
    assert collect([f], tmp_path / "work")[0].student == "smithjane_LATE_12345_900001_hw1"
    (sub,) = collect([f], tmp_path / "work", lms="canvas")
    assert sub.student == "12345" and sub.meta["late"]


# -- Moodle ---------------------------------------------------------------------------


def test_moodle_export(tmp_path):
    archive = make_zip(tmp_path / "moodle.zip", [
        (info("Jane Smith_101_assignsubmission_file_/hw1.ipynb"), nb_bytes()),
        (info("Jane Smith_101_assignsubmission_file_/hw1.pdf"), b"%PDF"),
        (info("Émile Zoé_102_assignsubmission_file_/my work/hw1 (final).ipynb"), nb_bytes("e = 1")),
        (info("John Doe_103_assignsubmission_onlinetext_/onlinetext.html"), b"<p>I forgot</p>"),
        (info("Old Style_104_assignsubmission_file_hw1.ipynb"), nb_bytes("o = 1")),
    ])
    assert detect_format(safe_extract(archive, tmp_path / "peek")) == "moodle"
    students = by_student(collect([archive], tmp_path / "work"))
    assert sorted(students) == ["101", "102", "103", "104"]
    (jane,) = students["101"]
    assert jane.path.name == "hw1.ipynb" and jane.meta["name"] == "Jane Smith" and jane.meta["lms"] == "moodle"
    assert [Path(f).name for f in jane.meta["ignored_files"]] == ["hw1.pdf"]
    assert students["102"][0].path.name == "hw1 (final).ipynb"
    assert students["103"][0].path.suffix == ".html"
    assert students["104"][0].meta["name"] == "Old Style"


def test_moodle_duplicates_across_downloads_use_file_times(tmp_path):
    early = make_zip(tmp_path / "first.zip", [
        (info("Jane Smith_101_assignsubmission_file_/hw1.ipynb", (2025, 3, 1, 9, 0, 0)), nb_bytes("v = 1"))])
    late = make_zip(tmp_path / "second.zip", [
        (info("Jane Smith_101_assignsubmission_file_/hw1.ipynb", (2025, 3, 2, 9, 0, 0)), nb_bytes("v = 2"))])
    subs = collect([late, early], tmp_path / "work")
    assert [(s.meta["source"], s.meta["superseded"]) for s in subs] == [(str(early), True), (str(late), False)]
    assert subs[0].sha256 != subs[1].sha256


# -- Gradescope -----------------------------------------------------------------------


def gradescope_zip(path: Path) -> Path:
    root = "assignment_77_export/"
    return make_zip(path, {
        root + "submission_metadata.yml": GRADESCOPE_METADATA.encode(),
        root + "submission_1001/hw1.ipynb": nb_bytes("j = 1"),
        root + "submission_1000/hw1.ipynb": nb_bytes("j = 2"),
        root + "submission_1000/extra/helper.ipynb": nb_bytes("h = 1"),
        root + "submission_1002/hw1.ipynb": nb_bytes("g = 1"),
        root + "submission_1003/hw1.ipynb": nb_bytes("u = 1"),
        "__MACOSX/" + root + "._submission_metadata.yml": b"junk",
    })


def test_gradescope_export(tmp_path):
    subs = collect([gradescope_zip(tmp_path / "export.zip")], tmp_path / "work", notebook_name="hw1.ipynb")
    students = by_student(subs)
    assert sorted(students) == ["12345", "777", "one_uni.edu", "submission_1003"]
    jane = students["12345"]
    # submission_1000 has the smaller id but the later time: time decides.
    assert [s.meta["gradescope_submission"] for s in jane] == ["submission_1001", "submission_1000"]
    assert [s.submitted_at for s in jane] == ["2025-03-08T07:10:00.123456+00:00", "2025-03-08T17:00:00+00:00"]
    assert [s.meta["superseded"] for s in jane] == [True, False]
    assert jane[-1].path.name == "hw1.ipynb" and jane[-1].meta["email"] == "jane@uni.edu"
    assert [Path(f).name for f in jane[-1].meta["ignored_files"]] == ["helper.ipynb"]
    one, two = students["one_uni.edu"][0], students["777"][0]
    assert one.path == two.path and one.sha256 == two.sha256
    assert one.meta["group"] == two.meta["group"] == ["one_uni.edu", "777"]
    assert two.meta["name"] == 'Pair "Two"'
    assert one.submitted_at == "2025-03-06T12:00:00+00:00"
    assert "not listed" in students["submission_1003"][0].meta["note"]


def test_gradescope_folder_without_zip(tmp_path):
    folder = tmp_path / "export"
    (folder / "submission_1001").mkdir(parents=True)
    (folder / "submission_metadata.yml").write_text(GRADESCOPE_METADATA)
    (folder / "submission_1001" / "hw1.ipynb").write_bytes(nb_bytes())
    (sub,) = collect([folder], tmp_path / "work")
    assert (sub.student, sub.meta["lms"], sub.meta["superseded"]) == ("12345", "gradescope", False)


def test_broken_gradescope_metadata_is_a_usage_error(tmp_path):
    folder = tmp_path / "export"
    (folder / "submission_1").mkdir(parents=True)
    (folder / "submission_metadata.yml").write_text('submission_1:\n  :submitters: "never closed\n')
    (folder / "submission_1" / "hw1.ipynb").write_bytes(nb_bytes())
    with pytest.raises(UsageError, match=r"cannot read .*submission_metadata.yml: line 2"):
        collect([folder], tmp_path / "work")


def test_yaml_subset_parser():
    data = parse_yaml_subset(GRADESCOPE_METADATA)
    entry = data["submission_1001"]
    assert entry[":submitters"][0] == {":name": "Jane Smith", ":sid": "12345", ":email": "jane@uni.edu"}
    assert entry[":created_at"] == "2025-03-07 23:10:00.123456789 -0800"
    assert entry[":results"]["tests"][0]["output"].startswith("multi-line output\n")
    assert entry[":history"] == []
    assert parse_yaml_subset("") is None
    assert parse_yaml_subset("a: 'it''s'  \nb: plain # comment\nc:\n- 1\n- - 2\n") == {
        "a": "it's", "b": "plain", "c": ["1", ["2"]]}
    assert parse_yaml_subset("k: |\n  line 1\n  line 2\nj: >\n  folded\n  text\n") == {
        "k": "line 1\nline 2", "j": "folded text"}
    assert parse_yaml_subset('k: "tab\\there \\u00e9"\n') == {"k": "tab\there é"}
    with pytest.raises(ValueError, match="tabs"):
        parse_yaml_subset("a:\n\tb: 1\n")


# -- hostile zips ---------------------------------------------------------------------


@pytest.mark.parametrize(("name", "message"), [
    ("../evil.ipynb", "climbs out"),
    ("ok/../../evil.ipynb", "climbs out"),
    ("ok\\..\\..\\evil.ipynb", "climbs out"),
    ("/etc/evil.ipynb", "absolute path"),
    ("C:\\Windows\\evil.ipynb", "absolute path"),
    ("\\\\server\\share\\evil.ipynb", "absolute path"),
])
def test_traversal_and_absolute_paths_are_refused(tmp_path, name, message):
    archive = make_zip(tmp_path / "bad.zip", [("fine.ipynb", nb_bytes()), (name, nb_bytes())])
    with pytest.raises(UsageError, match=message):
        collect([archive], tmp_path / "work")
    assert not (tmp_path / "evil.ipynb").exists()
    assert not any((tmp_path / "work").rglob("*.ipynb"))


def test_symlinks_are_refused(tmp_path):
    archive = make_zip(tmp_path / "link.zip", [
        ("fine.ipynb", nb_bytes()), (info("passwd.ipynb", mode=stat.S_IFLNK | 0o777), b"/etc/passwd")])
    with pytest.raises(UsageError, match="symbolic link"):
        collect([archive], tmp_path / "work")
    assert not any((tmp_path / "work").rglob("*.ipynb"))


def test_zip_bomb_is_refused_by_declared_and_by_actual_size(tmp_path):
    bomb = make_zip(tmp_path / "bomb.zip", {"big.ipynb": b"\0" * (3 * 2**20)})
    with pytest.raises(UsageError, match="expands to more than 2 MB"):
        collect([bomb], tmp_path / "work", max_total_bytes=2 * 2**20)
    # A header that lies about the size: zipfile stops at the declared size and the CRC check fails;
    # either way nothing is left behind.
    liar = tmp_path / "liar.zip"
    data = bytearray(bomb.read_bytes())
    with zipfile.ZipFile(bomb) as zf:
        zi = zf.infolist()[0]
    for offset in (data.find(b"PK\x03\x04") + 22, data.find(b"PK\x01\x02") + 24):
        data[offset:offset + 4] = (10).to_bytes(4, "little")
    liar.write_bytes(bytes(data))
    assert zi.file_size == 3 * 2**20
    with pytest.raises(UsageError, match=r"expands to more than|cannot be extracted"):
        safe_extract(liar, tmp_path / "out", max_total_bytes=2 * 2**20)
    assert not (tmp_path / "out").exists()


def test_too_many_files_is_refused(tmp_path):
    archive = make_zip(tmp_path / "many.zip", {f"s{i}.ipynb": nb_bytes() for i in range(6)})
    with pytest.raises(UsageError, match="more than 5 files"):
        collect([archive], tmp_path / "work", max_files=5)
    assert len(collect([archive], tmp_path / "work", max_files=6)) == 6


def test_duplicate_member_names_are_refused(tmp_path):
    archive = tmp_path / "dup.zip"
    with pytest.warns(UserWarning, match="Duplicate name"), zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("ana.ipynb", nb_bytes())
        zf.writestr("ana.ipynb", nb_bytes("evil = 1"))
    with pytest.raises(UsageError, match="twice"):
        collect([archive], tmp_path / "work")


def test_encrypted_members_are_refused(tmp_path):
    archive = make_zip(tmp_path / "locked.zip", {"ana.ipynb": nb_bytes()})
    data = bytearray(archive.read_bytes())
    for offset in (data.find(b"PK\x03\x04") + 6, data.find(b"PK\x01\x02") + 8):
        data[offset] |= 0x1
    archive.write_bytes(bytes(data))
    with pytest.raises(UsageError, match="password-protected"):
        collect([archive], tmp_path / "work")


def test_damaged_zip_is_a_usage_error(tmp_path):
    bad = tmp_path / "submissions.zip"
    bad.write_bytes(b"PK\x03\x04 this is not really a zip")
    with pytest.raises(UsageError, match="not a readable zip"):
        collect([bad], tmp_path / "work")


def test_symlinks_in_folders_are_not_followed(tmp_path):
    outside = tmp_path / "outside.ipynb"
    outside.write_bytes(nb_bytes("secret = 1"))
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "ana.ipynb").write_bytes(nb_bytes())
    os.symlink(outside, folder / "ben.ipynb")
    assert [s.student for s in collect([folder], tmp_path / "work")] == ["ana"]


def test_safe_extract_returns_relative_paths_and_keeps_times(tmp_path):
    archive = make_zip(tmp_path / "a.zip", [(info("x/y.ipynb", (2024, 1, 2, 3, 4, 6)), nb_bytes())])
    rels = safe_extract(archive, tmp_path / "out")
    assert rels == [PurePosixPath("x/y.ipynb")]
    mtime = (tmp_path / "out" / "x" / "y.ipynb").stat().st_mtime
    import datetime as dt

    assert dt.datetime.fromtimestamp(mtime).timetuple()[:6] == (2024, 1, 2, 3, 4, 6)


def test_the_same_export_twice_gives_each_attempt_once(tmp_path):
    archive = canvas_zip(tmp_path / "submissions.zip")
    once = collect([archive], tmp_path / "work")
    twice = collect([archive, archive], tmp_path / "work")
    assert [(s.student, s.sha256, s.meta["superseded"]) for s in twice] == [
        (s.student, s.sha256, s.meta["superseded"]) for s in once]


# -- zips written by `rlgrade submit` ------------------------------------------------


def test_a_folder_of_submit_zips_uses_the_manifests_student_ids(tmp_path):
    uploads = tmp_path / "uploads"
    uploads.mkdir()
    submit_zip(uploads / "a1_math-student42-submission.zip", "student42", "x = 42")
    submit_zip(uploads / "a1_math-alice-submission.zip", "alice", "x = 1")
    submit_zip(uploads / "a1_math-submission.zip", None, "x = 7")  # made without --student
    subs = collect([uploads], tmp_path / "work")
    students = by_student(subs)
    assert sorted(students) == ["a1_math", "alice", "student42"]
    (alice,) = students["alice"]
    assert alice.path.suffix == ".ipynb" and alice.path.is_file() and tmp_path / "work" in alice.path.parents
    assert nbformat.reads(alice.path.read_text(), as_version=4).cells[0].source == "x = 1"
    assert alice.meta["submit_zip"] == "a1_math-alice-submission.zip" and alice.meta["lms"] == "plain"
    assert "notes" not in alice.meta


def test_one_submit_zip_on_the_command_line(tmp_path):
    (sub,) = collect([submit_zip(tmp_path / "a1_math-alice-submission.zip", "alice")], tmp_path / "work")
    assert sub.student == "alice" and sub.path.suffix == ".ipynb"


def test_two_submit_zips_of_one_student_are_two_attempts(tmp_path):
    uploads = tmp_path / "uploads"
    uploads.mkdir()
    first = submit_zip(uploads / "first.zip", "alice", "x = 1")
    second = submit_zip(uploads / "second.zip", "alice", "x = 2")
    os.utime(first, (1_700_000_000, 1_700_000_000))
    os.utime(second, (1_700_000_100, 1_700_000_100))
    subs = by_student(collect([uploads], tmp_path / "work"))["alice"]
    assert [s.meta["superseded"] for s in subs] == [True, False]
    assert nbformat.reads(subs[-1].path.read_text(), as_version=4).cells[0].source == "x = 2"


def test_a_submit_zip_in_an_lms_export_keeps_the_lms_id_and_notes_the_difference(tmp_path):
    inner = submit_zip(tmp_path / "inner.zip", "student42")
    export = make_zip(tmp_path / "submissions.zip", {
        "smithjane_12345_900001_a1_math-student42-submission.zip": inner.read_bytes(),
        "doe_john_22222_900002_a1_math.ipynb": nb_bytes(),
    })
    students = by_student(collect([export], tmp_path / "work", lms="canvas"))
    (jane,) = students["12345"]
    assert jane.path.suffix == ".ipynb" and "note" not in jane.meta
    (note,) = jane.meta["notes"]
    assert "--student student42" in note and "graded as 12345" in note
    assert "notes" not in students["22222"][0].meta


def test_a_tampered_submit_zip_is_a_failed_submission_with_what_to_do(tmp_path):
    import json

    path = submit_zip(tmp_path / "a1_math-alice-submission.zip", "alice")
    with zipfile.ZipFile(path) as zf:
        manifest = json.loads(zf.read("manifest.json"))
    make_zip(path, {"a1_math.ipynb": nb_bytes("x = 'changed'"), "manifest.json": json.dumps(manifest).encode()})
    (sub,) = collect([path], tmp_path / "work")  # the batch goes on: this student gets a failed result
    assert sub.path == path and sub.student == "a1_math-alice"
    assert "does not match its manifest" in sub.meta["note"] and "submit again" in sub.meta["note"]
