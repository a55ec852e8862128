"""Tests for grader/records/scoring.py: the [late] table and late penalties."""

from __future__ import annotations

import datetime as dt
import tomllib

import pytest
from conftest import reconfigured

from grader.core.errors import ConfigError, UsageError
from grader.core.results import CheckResult, SubmissionResult
from grader.records.scoring import LatePolicy, apply_late_policy, format_duration, with_late_note

DEADLINE = "2025-03-07T23:59:00+00:00"


def result(score: float = 80.0, max_score: float = 100.0) -> SubmissionResult:
    status = "passed" if score == max_score else "failed"
    return SubmissionResult("hw1", "1", "ana", "ana.ipynb", "ab" * 32, "graded",
                            [CheckResult("q1_value", "q1", score, max_score, status, "", "visible")])


def policy(**kwargs) -> LatePolicy:
    return LatePolicy.from_toml({"deadline": DEADLINE, **kwargs})


def at(hours_late: float, minutes: float = 0.0) -> str:
    base = dt.datetime.fromisoformat(DEADLINE)
    return (base + dt.timedelta(hours=hours_late, minutes=minutes)).isoformat()


# -- the [late] table ----------------------------------------------------------


def test_from_toml_reads_toml_datetimes_and_strings():
    raw = tomllib.loads("""
        [late]
        deadline = 2025-03-07T23:59:00+01:00
        cutoff = "2025-03-10T23:59:00+01:00"
        penalty_per_day = 0.1
        max_days = 3
        grace_minutes = 15
    """)["late"]
    p = LatePolicy.from_toml(raw)
    assert p.deadline == dt.datetime(2025, 3, 7, 22, 59, tzinfo=dt.UTC)
    assert p.cutoff == dt.datetime(2025, 3, 10, 22, 59, tzinfo=dt.UTC)
    assert (p.penalty_per_day, p.max_days, p.grace_minutes) == (0.1, 3, 15.0)


@pytest.mark.parametrize(("table", "message"), [
    ({}, "missing deadline"),
    ({"deadline": "2025-03-07T23:59:00"}, "no UTC offset"),
    ({"deadline": dt.datetime(2025, 3, 7, 23, 59)}, "no UTC offset"),
    ({"deadline": "next friday"}, "not an ISO 8601 time"),
    ({"deadline": dt.date(2025, 3, 7)}, "must be a time"),
    ({"deadline": DEADLINE, "penalty_per_day": 10}, "between 0 and 1"),
    ({"deadline": DEADLINE, "penalty_per_day": "10%"}, "must be a number"),
    ({"deadline": DEADLINE, "penalty_per_day": True}, "must be a number"),
    ({"deadline": DEADLINE, "max_days": 1.5}, "whole number"),
    ({"deadline": DEADLINE, "max_days": -1}, "whole number"),
    ({"deadline": DEADLINE, "grace_minutes": -5}, "grace_minutes must be >= 0"),
    ({"deadline": DEADLINE, "cutoff": "2025-03-01T00:00:00+00:00"}, "must be after the deadline"),
    ({"deadline": DEADLINE, "penalty": 0.1}, "unknown key(s) penalty"),
])
def test_from_toml_rejects_bad_tables_with_clear_messages(table, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        LatePolicy.from_toml(table)


def test_late_policy_of_an_assignment(demo):
    """The [late] table is validated when assignment.toml loads, so the CLI, the batch and the portal agree."""
    assert demo.late is None
    p = reconfigured(demo, late={"deadline": DEADLINE, "penalty_per_day": 0.2}).late
    assert p is not None and p.penalty_per_day == 0.2
    with pytest.raises(ConfigError, match=r"demo/assignment.toml: \[late\]"):
        reconfigured(demo, late={"penalty_per_day": 0.2})
    with pytest.raises(ConfigError, match=r"demo/assignment.toml: \[late\] penalty_per_day must be a number"):
        reconfigured(demo, late={"deadline": DEADLINE, "penalty_per_day": "ten"})
    with pytest.raises(ConfigError, match="must be a table"):
        reconfigured(demo, top='late = "2025-03-07"')


# -- penalties ---------------------------------------------------------------------


def test_on_time_and_unknown_times_cost_nothing():
    p = policy(penalty_per_day=0.1)
    for when in (None, at(-1), DEADLINE):
        outcome = apply_late_policy(result(), when, p)
        assert (outcome.late_days, outcome.penalty_points, outcome.final_score, outcome.note) == (0.0, 0.0, 80.0, "")


def test_no_policy_means_no_penalty():
    outcome = apply_late_policy(result(), at(100), None)
    assert (outcome.penalty_points, outcome.final_score, outcome.note) == (0.0, 80.0, "")


def test_every_started_day_counts():
    p = policy(penalty_per_day=0.1)
    one = apply_late_policy(result(), at(0, 1), p)
    assert (one.days_charged, one.penalty_points, one.final_score) == (1, 10.0, 70.0)
    assert one.note == "Submitted 1 min late: \u221210% (\u221210 points)."
    exactly = apply_late_policy(result(), at(24), p)
    assert exactly.days_charged == 1 and exactly.late_days == 1.0
    more = apply_late_policy(result(), at(27), p)
    assert (more.days_charged, more.penalty_points, more.final_score) == (2, 20.0, 60.0)
    assert more.late_days == 1.125
    assert more.note == "Submitted 1 day 3 h late: \u221220% (\u221220 points)."


def test_penalty_is_a_share_of_the_max_score_and_floors_at_zero():
    p = policy(penalty_per_day=0.3)
    outcome = apply_late_policy(result(score=10.0), at(48, 30), p)
    assert outcome.days_charged == 3
    assert outcome.penalty_points == 90.0
    assert outcome.final_score == 0.0
    capped = apply_late_policy(result(score=10.0), at(24 * 9), p)
    assert capped.penalty_points == 100.0 and capped.final_score == 0.0


def test_naive_submission_time_is_utc():
    p = policy(penalty_per_day=0.1)
    outcome = apply_late_policy(result(), "2025-03-08T01:00:00", p)
    assert outcome.days_charged == 1


def test_time_zones_are_compared_as_instants():
    p = policy(penalty_per_day=0.1)
    # 00:30 in Paris on the 8th is 23:30 UTC on the 7th: on time.
    assert apply_late_policy(result(), "2025-03-08T00:30:00+01:00", p).penalty_points == 0.0


def test_grace_period_is_on_time_but_said():
    p = policy(penalty_per_day=0.1, grace_minutes=10)
    inside = apply_late_policy(result(), at(0, 9), p)
    assert (inside.penalty_points, inside.late_days, inside.final_score) == (0.0, 0.0, 80.0)
    assert "within the 10-minute grace period" in inside.note
    after = apply_late_policy(result(), at(0, 11), p)
    assert after.penalty_points == 10.0 and after.note.startswith("Submitted 11 min late")


def test_max_days_zeroes_the_score():
    p = policy(penalty_per_day=0.1, max_days=2)
    ok = apply_late_policy(result(), at(47), p)
    assert (ok.penalty_points, ok.zeroed) == (20.0, False)
    late = apply_late_policy(result(), at(49), p)
    assert (late.penalty_points, late.final_score, late.zeroed) == (100.0, 0.0, True)
    assert "more than the 2 days late work is accepted" in late.note
    assert "score is set to 0 (\u2212100 points)" in late.note


def test_cutoff_zeroes_the_score():
    p = policy(cutoff="2025-03-09T23:59:00+00:00")
    before = apply_late_policy(result(), at(30), p)
    assert before.penalty_points == 0.0 and before.note == "Submitted 1 day 6 h late (no late penalty applies)."
    after = apply_late_policy(result(), at(49), p)
    assert after.zeroed and after.final_score == 0.0
    assert "after the final cutoff (2025-03-09 23:59 UTC)" in after.note


def test_cutoff_respects_the_grace_period_and_the_deadline_offset():
    p = LatePolicy.from_toml({"deadline": "2025-03-07T23:59:00-05:00", "cutoff": "2025-03-08T23:59:00-05:00",
                              "grace_minutes": 5})
    assert not apply_late_policy(result(), "2025-03-09T00:02:00-05:00", p).zeroed
    out = apply_late_policy(result(), "2025-03-09T00:05:00-05:00", p)
    assert out.zeroed and "2025-03-08 23:59 UTC-05:00" in out.note


def test_lms_late_marker_without_time_is_only_noted():
    outcome = apply_late_policy(result(), None, policy(penalty_per_day=0.5), lms_late=True)
    assert outcome.penalty_points == 0.0 and outcome.final_score == 80.0
    assert "marked this submission late" in outcome.note


def test_bad_submission_time_is_a_usage_error():
    with pytest.raises(UsageError, match="not an ISO 8601 time"):
        apply_late_policy(result(), "yesterday", policy())


def test_one_point_is_singular_and_fractions_are_rounded():
    p = policy(penalty_per_day=0.1)
    outcome = apply_late_policy(result(score=10.0, max_score=10.0), at(1), p)
    assert outcome.note.endswith("(\u22121 point).")
    third = apply_late_policy(result(score=3.0, max_score=3.0), at(1), policy(penalty_per_day=1 / 3))
    assert third.note.endswith("\u221233.33% (\u22121 point).")


def test_with_late_note_copies_and_is_idempotent():
    r = result()
    outcome = apply_late_policy(r, at(27), policy(penalty_per_day=0.1))
    noted = with_late_note(r, outcome)
    assert r.notes == [] and noted.notes == [outcome.note]
    assert with_late_note(noted, outcome).notes == [outcome.note]
    assert noted.score == r.score  # the checks' raw scores are kept
    on_time = apply_late_policy(r, at(-1), policy())
    assert with_late_note(r, on_time) is r


@pytest.mark.parametrize(("seconds", "text"), [
    (0, "less than a minute"), (59, "less than a minute"), (60, "1 min"), (3600, "1 h"), (3660, "1 h 1 min"),
    (86_400, "1 day"), (2 * 86_400 + 7200 + 60, "2 days 2 h"),
])
def test_format_duration(seconds, text):
    assert format_duration(seconds) == text
