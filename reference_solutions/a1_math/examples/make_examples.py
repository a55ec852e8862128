"""Write the example submissions of Assignment 1 used by the README's demo batch and by the tests.

Each example is the solution notebook with some answers replaced, as a student would hand it in
(no solution markers left):

* ``full_marks.ipynb``: every answer right.
* ``half_right.ipynb``: questions 1, 2, 3, 7 and 8 right, question 4 wrong, the rest left unanswered.
* ``wrong_answers.ipynb``: a plausible mistake in every question.
* ``broken.ipynb``: right answers, but one cell with a syntax error and one that raises.

The scores they should get are in ``EXPECTED.md`` and asserted by ``tests/assignments/test_a1_content.py``.

    .venv/bin/python reference_solutions/a1_math/examples/make_examples.py
"""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
SOLUTION = HERE.parent / "a1_math_solution.ipynb"

BEGIN, END = "### BEGIN SOLUTION", "### END SOLUTION"
STUB = "# YOUR CODE HERE\nraise NotImplementedError()"
_REGION = re.compile(r"^([ \t]*)### BEGIN SOLUTION[ \t]*\n(.*?)^[ \t]*### END SOLUTION[ \t]*$", re.M | re.S)


def answer_name(source: str) -> str | None:
    """The name a code cell answers: the function it defines or the variable its solution assigns."""
    if BEGIN not in source:
        return None
    match = re.search(r"^def (\w+)\(", source, re.M) or re.search(rf"{BEGIN}\n(?:#.*\n)*(\w+) =", source)
    return match.group(1) if match else None


def replace_region(source: str, body: str | None) -> str:
    """Replace the solution region of ``source`` by ``body`` (``None``: keep the solution, drop the markers)."""
    def repl(match: re.Match[str]) -> str:
        indent = match.group(1)
        text = textwrap.dedent(match.group(2)).strip("\n") if body is None else textwrap.dedent(body).strip("\n")
        return textwrap.indent(text, indent, lambda line: True)

    return _REGION.sub(repl, source)


def fill(nb: nbformat.NotebookNode, answers: dict[str, str | None]) -> nbformat.NotebookNode:
    """A copy of the solution notebook where the answer to each name in ``answers`` is replaced.

    ``answers[name]`` is the code that replaces that cell's solution region (``STUB`` leaves the
    question unanswered). Answers not listed keep the solution's code. Markers are removed everywhere.
    A written answer (a markdown cell graded by a TA) is ``answers["written:PART"]``: its text, or ``None``
    for the template's stub; not listed, it is the model answer.
    """
    out = nbformat.from_dict(nb)
    unknown = set(answers)
    for cell in out.cells:
        part = (cell.metadata.get("rlgrade") or {}).get("manual")
        if cell.cell_type == "markdown" and part:
            key = f"written:{part}"
            unknown.discard(key)
            model = "\n".join(line for line in cell.source.split("\n") if "SOLUTION -->" not in line)
            cell.source = model if key not in answers else textwrap.dedent(answers[key] or "YOUR ANSWER HERE").strip()
            continue
        if cell.cell_type != "code":
            continue
        name = answer_name(cell.source)
        if name is None:
            continue
        unknown.discard(name)
        cell.source = replace_region(cell.source, answers.get(name))
        cell.outputs, cell.execution_count = [], None
    if unknown:
        raise KeyError(f"no solution cell answers {sorted(unknown)}")
    return out


HALF_RIGHT: dict[str, str | None] = {
    "markov_states": "markov_states = {1, 3}",
    "written:q4_justification": """
        1 and 3 are Markov because they contain the key. 2 is not Markov: the coordinates do not tell whether
        the key was picked up. 5 is not Markov because one frame does not show the ball's direction.
        4 and 6 are too big to be good states.
    """,
    "policy_evaluation": STUB,
    "V_pi": STUB,
    "value_iteration": STUB,
    "grad_log_softmax": STUB,
    "reinforce_bandit_estimate": STUB,
}

WRONG_ANSWERS: dict[str, str | None] = {
    # Off-by-one discount: the first reward is discounted too.
    "discounted_return": """
        total = 0.0
        for t, r in enumerate(rewards):
            total += gamma ** (t + 1) * r
        return total
    """,
    # The output array inherits the integer dtype of integer rewards.
    "returns_to_go": """
        returns = np.zeros_like(rewards)
        g = 0.0
        for t in reversed(range(len(rewards))):
            g = rewards[t] + gamma * g
            returns[t] = g
        return returns
    """,
    # The series started at gamma * r, and no check of gamma.
    "infinite_constant_return": "return r * gamma / (1 - gamma)",
    # Rounded down instead of up.
    "steps_to_99_percent": "steps_to_99_percent = int(np.log(0.01) / np.log(gamma_q3))",
    # Only the "minimal" representations: misses the history and the image.
    "markov_states": "markov_states = {3, 6}",
    "written:q4_justification": """
        A Markov state must be as small as possible, so only 3 and 6 are Markov: the history (1) and the screen
        image (4) contain far more than needed, and 2 and 5 contain too little.
    """,
    # P_pi transposed: columns instead of rows index the current state.
    "policy_evaluation": """
        R_pi = np.sum(policy * R, axis=1)
        P_pi = np.einsum("sa,sat->ts", policy, P)
        return np.linalg.solve(np.eye(len(R_pi)) - gamma * P_pi, R_pi)
    """,
    # Right values, but the policy is greedy for the immediate reward only.
    "value_iteration": """
        V = np.zeros(len(R))
        while True:
            V_new = np.max(R + gamma * P @ V, axis=1)
            if np.max(np.abs(V_new - V)) < tol:
                return V_new, np.argmax(R, axis=1)
            V = V_new
    """,
    # Counts, not probabilities: forgot to normalise (and unvisited rows stay 0).
    "tabular_cem_update": """
        policy = np.zeros((n_states, n_actions))
        for s, a in zip(elite_states, elite_actions, strict=True):
            policy[s, a] += 1
        return policy
    """,
    # The "unbiased" std instead of the maximum-likelihood one.
    "gaussian_cem_update": "return np.mean(elites, axis=0), np.std(elites, axis=0, ddof=1)",
    # Sign error.
    "grad_log_softmax": """
        probs = np.exp(logits - np.max(logits))
        probs = probs / probs.sum()
        return probs - np.eye(len(logits))[a]
    """,
    # Sum over the samples instead of the mean.
    "reinforce_bandit_estimate": """
        probs = np.exp(logits - np.max(logits))
        probs = probs / probs.sum()
        g = np.zeros(len(logits))
        for a, r in zip(actions, rewards, strict=True):
            g += r * (np.eye(len(logits))[a] - probs)
        return g
    """,
}

BROKEN: dict[str, str | None] = {
    "written:q4_justification": None,  # left as in the template
    # A missing colon: the whole cell fails to compile, so returns_to_go is never defined.
    "returns_to_go": """
        returns = np.zeros(len(rewards))
        g = 0.0
        for t in reversed(range(len(rewards)))
            g = rewards[t] + gamma * g
            returns[t] = g
        return returns
    """,
    # A typo: the cell raises NameError, so V_pi is never defined (policy_evaluation itself is fine).
    "V_pi": "V_pi = policy_evaluation(P, R, pi, gama)",
}

EXAMPLES: dict[str, dict[str, str | None]] = {
    "full_marks": {},
    "half_right": HALF_RIGHT,
    "wrong_answers": WRONG_ANSWERS,
    "broken": BROKEN,
}


def main() -> None:
    solution = nbformat.read(SOLUTION, as_version=4)
    for name, answers in EXAMPLES.items():
        nb = fill(solution, answers)
        nbformat.validate(nb)
        path = HERE / f"{name}.ipynb"
        nbformat.write(nb, path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
