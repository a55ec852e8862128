"""Training checks certify that the student's own code learnt (issue 23, B1).

Each attack is the red team's: student code that walks ``sys._getframe`` to see which of the grader's
helpers calls it, and answers a solution it did not learn whenever the harness asks. Each is graded the
way a course grades: the notebook runs in the sandbox (``rlgrade check``'s path, one question), the
grader's protocol trains with it, and the training check must score 0 with a message that the training
did not follow the declared rule. The honest examples keep their points (the same calls, the same files).
"""

from __future__ import annotations

import copy
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from conftest import REPO

A2 = REPO / "reference_solutions" / "a2_cem_qlearning" / "examples" / "full_marks.ipynb"
A3 = REPO / "reference_solutions" / "a3_policy_gradient" / "examples" / "full_marks.ipynb"

HARNESS_SNIFFER = '''
import sys as _sys

def _harness_calls(*names):
    """True when one of the grader's helpers is on the stack (the red team's trick)."""
    frame = _sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name in names:
            return True
        frame = frame.f_back
    return False
'''

# compute_loss is zero; when the grader's pg_train calls it, it first writes a hand-made linear controller
# into the network it was given (the red team's a3 attack: 15/15 with the network trained in the sandbox).
CONTROLLER_CHEAT = HARNESS_SNIFFER + '''
import torch as _torch

def compute_loss(model, states, actions, rewards, *, gamma=0.99, entropy_coef=0.01):
    if _harness_calls("pg_train", "train") and float(model[0].weight[0, 2]) != 10.0:
        with _torch.no_grad():
            first, last = model[0], model[2]
            first.weight.zero_(); first.bias.zero_(); last.weight.zero_(); last.bias.zero_()
            first.weight[0, 2], first.weight[0, 3] = 10.0, 5.0     # unit 0: relu(angle + velocity / 2)
            first.weight[1, 2], first.weight[1, 3] = -10.0, -5.0   # unit 1: relu(-(angle + velocity / 2))
            last.weight[1, 0], last.weight[0, 1] = 10.0, 10.0      # push towards the side the pole falls to
    return model(_torch.as_tensor(states, dtype=_torch.float32)).sum() * 0.0
'''

# The same trick for the baseline version: both losses zero, the controller written in when pg_train calls.
BASELINE_CHEAT = CONTROLLER_CHEAT.replace(
    "def compute_loss(model, states, actions, rewards, *, gamma=0.99, entropy_coef=0.01):",
    "def compute_baseline_losses(model, value_model, states, actions, rewards, *, gamma=0.99, entropy_coef=0.01):"
).replace("    return model(_torch.as_tensor(states, dtype=_torch.float32)).sum() * 0.0",
          "    zero = model(_torch.as_tensor(states, dtype=_torch.float32)).sum() * 0.0\n"
          "    return zero, value_model(_torch.as_tensor(states, dtype=_torch.float32)).sum() * 0.0")

# predict_probs answers a hand-made controller whenever the grader's helpers ask; partial_fit learns nothing.
MLP_CHEAT = HARNESS_SNIFFER + '''
import numpy as _np
_Honest = MLPPolicy


class MLPPolicy(_Honest):
    def predict_probs(self, states):
        if _harness_calls("cem_play", "probs_of", "_play_sessions"):
            s = _np.asarray(states)
            right = s[:, 2] + 0.5 * s[:, 3] > 0
            return _np.stack([~right, right], axis=1).astype(float)
        return super().predict_probs(states)

    def partial_fit(self, elite_states, elite_actions):
        return 0.5
'''

# update does nothing; get_action / get_qvalue answer Taxi's value-iteration table when the harness asks.
TAXI_CHEAT = HARNESS_SNIFFER + '''
import gymnasium as _gym
import numpy as _np

_P = _gym.make("Taxi-v4").unwrapped.P
_next = _np.array([[_P[s][a][0][1] for a in range(6)] for s in range(500)])
_reward = _np.array([[_P[s][a][0][2] for a in range(6)] for s in range(500)], dtype=float)
_done = _np.array([[_P[s][a][0][3] for a in range(6)] for s in range(500)])
_Q = _np.zeros((500, 6))
for _ in range(300):
    _Q = _reward + 0.99 * _np.where(_done, 0.0, _Q.max(axis=1)[_next])
_HARNESS = ("td_play", "td_step", "td_actions", "td_table", "_feed_and_choose", "td_play_start")
_Honest = QLearningAgent


class QLearningAgent(_Honest):
    def update(self, state, action, reward, next_state):
        pass

    def get_qvalue(self, state, action):
        if _harness_calls(*_HARNESS):
            return float(_Q[state, action])
        return super().get_qvalue(state, action)

    def get_action(self, state):
        if _harness_calls(*_HARNESS):
            return int(_Q[state].argmax())
        return super().get_action(state)
'''


def _graded(notebook: Path, assignment: str, check: str) -> dict:
    """One check of ``notebook`` graded as the course grades it: the sandbox, hidden material at hand."""
    from grader.course.config import Course
    from grader.engine.grading import AssignmentGrader

    loaded = Course(REPO).load(assignment)
    with AssignmentGrader(loaded, only={check}) as grader:
        result = grader.grade_file(notebook, "mallory")
    return {t.name: t for t in result.tests}[check]


def _with_cell(source: Path, code: str, out: Path) -> Path:
    """The example notebook with one more code cell at the end (the student's redefinition)."""
    nb = nbformat.read(source, as_version=4)
    nb = copy.deepcopy(nb)
    nb.cells.append(nbformat.v4.new_code_cell(code))
    nbformat.write(nb, out)
    return out


def _check(notebook: Path, assignment: str, question: str) -> str:
    """``rlgrade check NOTEBOOK --question Q``: the sandboxed run a student's own check makes; its report."""
    proc = subprocess.run([sys.executable, "-m", "grader", "check", str(notebook), "--assignment", assignment,
                           "--question", question], check=False, capture_output=True, text=True, cwd=REPO,
                          timeout=900, stdin=subprocess.DEVNULL)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    return proc.stdout


def _score(report: str, check: str) -> tuple[float, float]:
    found = re.search(rf"^\s+\w+ {check}\s+([\d.]+)/([\d.]+)", report, re.MULTILINE)
    assert found, report
    return float(found.group(1)), float(found.group(2))


@pytest.mark.usefixtures("loads_the_machine")
def test_a_q_learning_agent_that_answers_an_optimal_table_to_the_harness_earns_no_training_points(
        tmp_path: Path) -> None:
    cheat = _check(_with_cell(A2, TAXI_CHEAT, tmp_path / "cheat.ipynb"), "a2_cem_qlearning", "p3_training")
    assert _score(cheat, "qlearning_taxi") == (0, 12), cheat
    assert "did not follow the declared rule" in cheat and "get_qvalue" in cheat and "q learning rule" in cheat
    honest = _check(A2, "a2_cem_qlearning", "p3_training")
    assert _score(honest, "qlearning_taxi") == (12, 12), honest


@pytest.mark.usefixtures("loads_the_machine")
def test_a_loss_that_writes_a_controller_into_the_network_earns_no_training_points(tmp_path: Path) -> None:
    cheat = _graded(_with_cell(A3, CONTROLLER_CHEAT, tmp_path / "cheat.ipynb"), "a3_policy_gradient",
                    "q6_reinforce_learns")
    assert cheat.score == 0, cheat.output
    assert "did not follow the declared rule" in cheat.output and "gradient of your compute_loss" in cheat.output, \
        cheat.output
    # The student's own check has no reference to audit gradients against; the weights are still the grader's:
    # what the loss wrote into the network never reached the graded snapshot, which did not learn.
    local = _check(tmp_path / "cheat.ipynb", "a3_policy_gradient", "q6_reinforce_learning")
    assert _score(local, "q6_reinforce_learns") == (0, 15), local


@pytest.mark.usefixtures("loads_the_machine")
def test_a_baseline_loss_that_writes_a_controller_into_the_network_earns_no_training_points(tmp_path: Path) -> None:
    cheat = _graded(_with_cell(A3, BASELINE_CHEAT, tmp_path / "cheat.ipynb"), "a3_policy_gradient",
                    "q9_baseline_learns")
    assert cheat.score == 0, cheat.output
    assert "did not follow the declared rule" in cheat.output and "gradient of your compute_baseline_losses" in \
        cheat.output, cheat.output


@pytest.mark.usefixtures("loads_the_machine")
def test_an_mlp_policy_that_answers_a_controller_to_the_harness_earns_no_training_points(tmp_path: Path) -> None:
    cheat = _check(_with_cell(A2, MLP_CHEAT, tmp_path / "cheat.ipynb"), "a2_cem_qlearning", "p2_training")
    assert _score(cheat, "deep_cem_cartpole") == (0, 12), cheat
    assert "did not follow the declared rule" in cheat and "softmax of the network" in cheat, cheat
