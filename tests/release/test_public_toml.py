"""The assignment.toml that ships to students: no comments, no private file names, the same values."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from grader.core.errors import ConfigError
from grader.release.public_toml import public_toml, strip_comments

REPO = Path(__file__).resolve().parents[2]


def test_comments_go_and_strings_stay():
    text = '''# a comment naming reference_solutions/a1/hidden_checks.py
title = "a # not a comment"   # but this is
note = 'single # quoted'
escaped = "a \\" # still a string"
multi = """
line # kept
"""
lit = \'\'\'x # kept too\'\'\'
values = [1, 2,  # one
          3]
'''
    out = strip_comments(text)
    assert "reference_solutions" not in out and "but this is" not in out and "# one" not in out
    assert "a # not a comment" in out and "line # kept" in out
    assert tomllib.loads(out) == tomllib.loads(text)


def test_the_parameters_module_is_not_named():
    out = public_toml('[parameters]\nmodule = "secret_draws.py"\n[parameters.ranges]\ng = { choices = [1, 2] }\n')
    assert tomllib.loads(out) == {"parameters": {"private": True, "ranges": {"g": {"choices": [1, 2]}}}}
    assert "secret_draws" not in out


def test_private_file_keys_are_dropped_and_the_rest_is_verified():
    text = '[files]\nhidden_checks = "h.py"  # private\nreference = "r.py"\ndata = ["d.csv"]\n'
    out = public_toml(text)
    assert tomllib.loads(out) == {"files": {"data": ["d.csv"]}}
    assert "h.py" not in out and "r.py" not in out
    with pytest.raises(ConfigError):
        public_toml("title = \n")


@pytest.mark.parametrize("name", ["a1_math", "a2_cem_qlearning", "a3_policy_gradient"])
def test_every_course_config_has_a_public_version(name):
    original = (REPO / "assignments" / name / "assignment.toml").read_text()
    public = public_toml(original)
    expected = tomllib.loads(original)  # no private [files] keys in the course
    if "module" in expected.get("parameters", {}):  # the private module drawing per-student parameters is not named
        expected["parameters"] = {**{k: v for k, v in expected["parameters"].items() if k != "module"}, "private": True}
    assert tomllib.loads(public) == expected
    assert "reference_solutions" not in public and "hidden_checks.py" not in public and "parameters.py" not in public
    assert public.count("#") == 1  # the header line, nothing of the instructor's
