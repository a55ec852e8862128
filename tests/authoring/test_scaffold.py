"""``rlgrade new``: a scaffolded assignment validates as it is, in a fresh course directory."""

from __future__ import annotations

import io
import runpy
from contextlib import redirect_stdout
from pathlib import Path

import nbformat
import pytest

from grader.authoring.scaffold import new_assignment
from grader.authoring.strip_solutions import template_is_current
from grader.authoring.validate import validate_assignment
from grader.core.errors import UsageError
from grader.course.config import Course


@pytest.fixture(scope="module")
def scaffolded(tmp_path_factory) -> Path:
    course = tmp_path_factory.mktemp("fresh") / "course"  # does not exist yet
    new_assignment(course, "a9_intro")
    return course


def test_scaffold_validates_out_of_the_box(scaffolded):
    assignment = Course(scaffolded).load("a9_intro")
    report = validate_assignment(assignment)
    assert report.ok, [(i.name, i.details) for i in report.items if not i.ok]
    assert report.results["solution"].score == 3 and report.results["template"].score == 0


def test_scaffold_has_a_public_and_a_hidden_check(scaffolded):
    assignment = Course(scaffolded).load("a9_intro")
    assert [(c.name, c.visibility) for c in assignment.checks] == [("q1_small_cases", "visible"),
                                                                   ("q1_random_episodes", "hidden")]
    assert assignment.reference_file is not None and assignment.hidden_checks_file is not None


def test_template_hides_the_solution_and_the_author_notes(scaffolded):
    template = nbformat.read(str(scaffolded / "assignments/a9_intro/a9_intro.ipynb"), as_version=4)
    text = "\n".join(c.source for c in template.cells)
    assert "raise NotImplementedError()" in text
    assert "reversed(list(rewards))" not in text and "Author's notes" not in text
    assert template.metadata["rlgrade"]["assignment"] == "a9_intro"


def test_the_regeneration_script_writes_the_same_template(scaffolded):
    private = scaffolded / "reference_solutions/a9_intro"
    template = scaffolded / "assignments/a9_intro/a9_intro.ipynb"
    template.unlink()
    runpy.run_path(str(private / "make_template.py"))
    assert template_is_current(private / "a9_intro_solution.ipynb", template) == (True, "")


def test_new_refuses_existing_and_bad_names(scaffolded):
    with pytest.raises(UsageError, match="already exists"):
        new_assignment(scaffolded, "a9_intro")
    with pytest.raises(UsageError, match="must start with a letter"):
        new_assignment(scaffolded, "9lives")
    assert Course(scaffolded).assignment_names() == ["a9_intro"]


# --------------------------------------------------------------------- the RL kinds

# What the student-visible messages of a training check must never name: the grader's helpers.
GRADER_INTERNALS = ("harness", "rlgrade_rl", "td_step", "td_actions", "td_start", "pg_act", "pg_train", "pg_start",
                    "_student", "_answer", "training helpers", "student_side")

LAKE_AGENT = '''
class QLearningAgent:
    """Tabular Q-learning with an epsilon-greedy behaviour policy (written from the lecture, not the template)."""

    def __init__(self, alpha, epsilon, discount, get_legal_actions):
        self.get_legal_actions = get_legal_actions
        self._qvalues = defaultdict(lambda: defaultdict(lambda: 0.0))
        self.alpha = alpha
        self.epsilon = epsilon
        self.discount = discount

    def get_qvalue(self, state, action):
        return self._qvalues[state][action]

    def set_qvalue(self, state, action, value):
        self._qvalues[state][action] = value

    def get_value(self, state):
        actions = list(self.get_legal_actions(state))
        return float(np.max([self.get_qvalue(state, a) for a in actions])) if actions else 0.0

    def update(self, state, action, reward, next_state):
        q = self.get_qvalue(state, action)
        self.set_qvalue(state, action, q + self.alpha * (reward + self.discount * self.get_value(next_state) - q))

    def get_best_action(self, state):
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        values = np.array([self.get_qvalue(state, a) for a in actions])
        return actions[int(np.random.choice(np.flatnonzero(values == values.max())))]

    def get_action(self, state):
        actions = list(self.get_legal_actions(state))
        if not actions:
            return None
        if np.random.rand() < self.epsilon:
            return actions[np.random.randint(len(actions))]
        return self.get_best_action(state)
'''

POLE_ANSWERS = {
    "q1-answer": '''
def get_cumulative_rewards(rewards, gamma):
    out, g = [], 0.0
    for r in list(rewards)[::-1]:
        g = r + gamma * g
        out.append(g)
    return np.array(out[::-1], dtype=float)
''',
    "q2-answer": '''
def compute_loss(model, states, actions, rewards, gamma, entropy_coef):
    g = torch.tensor(get_cumulative_rewards(rewards, gamma), dtype=torch.float32)
    advantages = (g - g.mean()) / (g.std(unbiased=False) + 1e-8)
    dist = torch.distributions.Categorical(logits=model(torch.tensor(np.array(states), dtype=torch.float32)))
    log_probs = dist.log_prob(torch.tensor(np.array(actions)))
    return -(log_probs * advantages).mean() - entropy_coef * dist.entropy().mean()
''',
    "q3-answer": '''
def predict_probs(states):
    logits = model(torch.from_numpy(np.asarray(states, dtype=np.float32)))
    return torch.softmax(logits, dim=-1).detach().numpy()


def sample_actions(probs):
    cumulative = np.cumsum(np.asarray(probs, dtype=np.float64), axis=1)
    return (np.random.random((len(cumulative), 1)) > cumulative[:, :-1]).sum(axis=1)
''',
}


def answered(course: Path, name: str, answers: dict[str, str], path: Path) -> Path:
    """The template with the answer cells replaced: a student's submission."""
    nb = nbformat.read(str(course / "assignments" / name / f"{name}.ipynb"), as_version=4)
    for cell in nb.cells:
        if cell.get("id") in answers:
            cell.source = answers[cell["id"]].strip("\n")
    nbformat.write(nb, str(path))
    return path


@pytest.fixture(scope="module")
def rl_course(tmp_path_factory) -> Path:
    course = tmp_path_factory.mktemp("rl") / "course"
    new_assignment(course, "a8_lake", "tabular-rl")
    new_assignment(course, "a8_pole", "policy-gradient")
    return course


def test_each_rl_kind_has_a_unit_check_a_hidden_check_and_one_declared_performance_check(rl_course):
    for name, protocol in (("a8_lake", "tabular_td"), ("a8_pole", "reinforce")):
        assignment = Course(rl_course).load(name)
        kinds = [(c.visibility, c.kind, c.training.kind if c.training else None) for c in assignment.checks]
        assert kinds == [("visible", "unit", None), ("hidden", "unit", None), ("visible", "performance", protocol)]
        assert assignment.reference_file is not None and assignment.hidden_checks_file is not None


def test_the_public_checks_literal_values_are_the_references(rl_course):
    checks = runpy.run_path(str(rl_course / "assignments/a8_lake/checks.py"))
    reference = runpy.run_path(str(rl_course / "reference_solutions/a8_lake/reference.py"))
    agent = reference["QLearningAgent"](checks["ALPHA"], 0.0, checks["DISCOUNT"], lambda s: range(4))
    for (s, a, r, s2), expected in zip(checks["STREAM"], checks["EXPECTED"], strict=True):
        agent.update(s, a, r, s2)
        assert agent.get_qvalue(s, a) == pytest.approx(expected, rel=1e-12)
    assert {(s, a): agent.get_qvalue(s, a) for s in range(3) for a in range(4) if agent.get_qvalue(s, a)} == \
        pytest.approx(checks["FINAL"], rel=1e-12)
    checks = runpy.run_path(str(rl_course / "assignments/a8_pole/checks.py"))
    reference = runpy.run_path(str(rl_course / "reference_solutions/a8_pole/reference.py"))
    for (rewards, gamma), expected in checks["CASES"]:
        assert reference["get_cumulative_rewards"](rewards, gamma) == pytest.approx(expected, rel=1e-12)


def test_each_rl_scaffold_releases_through_its_leak_check(rl_course, tmp_path):
    from grader.release.bundle import release_assignment

    for name in ("a8_lake", "a8_pole"):
        report = release_assignment(Course(rl_course).load(name), tmp_path / name)
        assert report.leaks == [] and (report.out_dir / f"{name}.ipynb").is_file()


def validated_then_graded(course: Path, name: str, right: dict[str, str], wrong: dict[str, str], tmp_path: Path):
    """Validate the assignment, grade a right and a wrong submission (the right one must get full marks)."""
    from grader.engine.grading import AssignmentGrader

    assignment = Course(course).load(name)
    report = validate_assignment(assignment)
    assert report.ok, [(i.name, i.details) for i in report.items if not i.ok]
    with AssignmentGrader(assignment, forbidden=()) as grader:
        results = {student: grader.grade_file(answered(course, name, answers, tmp_path / f"{student}.ipynb"), student)
                   for student, answers in (("right", right), ("wrong", wrong))}
    right = results["right"]
    assert right.score == right.max_score == 10, [(t.name, t.output) for t in right.tests]
    return results["wrong"]


def assert_names_only(message: str, function: str) -> None:
    assert f"your `{function}`" in message, message
    assert not [word for word in GRADER_INTERNALS if word in message], message


@pytest.mark.slow
def test_tabular_rl_scaffold_validates_and_grades_a_right_and_a_wrong_agent(rl_course, tmp_path):
    wrong = LAKE_AGENT.replace("return actions[np.random.randint(len(actions))]",
                               "return random.choice(self.get_legal_actions)")  # forgot to call it
    result = validated_then_graded(rl_course, "a8_lake", {"q1-answer": LAKE_AGENT}, {"q1-answer": wrong}, tmp_path)
    scores = {t.name: t.score for t in result.tests}
    assert scores == {"q1_update_stream": 3, "q1_random_streams": 2, "q2_frozenlake": 0}
    training = next(t for t in result.tests if t.name == "q2_frozenlake")
    assert training.status == "failed" and "episode 1" in training.output
    assert_names_only(training.output, "get_action")


@pytest.mark.slow
def test_policy_gradient_scaffold_validates_and_grades_a_right_and_a_wrong_policy(rl_course, tmp_path):
    wrong = dict(POLE_ANSWERS, **{"q3-answer": POLE_ANSWERS["q3-answer"].split("def sample_actions")[0] + '''
def sample_actions(probs):
    return np.random.choice(2, p=probs)  # one draw for the whole batch: p must be one row
'''})
    result = validated_then_graded(rl_course, "a8_pole", POLE_ANSWERS, wrong, tmp_path)
    assert {t.name: t.score for t in result.tests} == {"q1_course_example": 2, "q2_loss_random": 3, "q3_cartpole": 0}
    training = next(t for t in result.tests if t.name == "q3_cartpole")
    assert training.status == "failed" and "episodes 1 to 10" in training.output
    assert_names_only(training.output, "sample_actions")


def test_new_scaffolds_the_kind_asked_for_on_the_command_line(tmp_path):
    from test_cli import rlgrade

    import grader.cli as cli

    code, out, _ = rlgrade("--course", str(tmp_path), "new", "a7_lake", "--kind", "tabular-rl")
    assert code == 0 and "(tabular-rl)" in out and "[checks.training]" in out
    assert "protocol = \"tabular_td\"" in (tmp_path / "assignments/a7_lake/assignment.toml").read_text()
    with pytest.raises(SystemExit):  # argparse: the usage line and the three kinds to choose from
        rlgrade("--course", str(tmp_path), "new", "a7_other", "--kind", "dqn")
    with pytest.raises(UsageError, match="unknown kind 'dqn'; choose one of: basic, tabular-rl, policy-gradient"):
        new_assignment(tmp_path, "a7_other", "dqn")
    assert not (tmp_path / "assignments/a7_other").exists()
    help_text = io.StringIO()
    with redirect_stdout(help_text), pytest.raises(SystemExit):
        cli.main(["new", "--help"])
    assert "policy-gradient  REINFORCE" in help_text.getvalue()
    assert "tabular-rl       a Q-learning" in help_text.getvalue()
