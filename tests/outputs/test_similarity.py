"""Tests for grader/outputs/similarity.py: normalisation, winnowing, template exclusion, fragments, scale."""

from __future__ import annotations

import random
import time

import nbformat
import pytest
from conftest import make_notebook

from grader.outputs.similarity import (
    collect_solution_code,
    find_similar,
    fingerprints,
    normalise,
    solution_code,
    template_code,
)

TEMPLATE = '''
import numpy as np

def discounted_returns(rewards, gamma):
    """Return the discounted return of every step."""
    # YOUR CODE HERE
    raise NotImplementedError

def greedy_action(q_values, state):
    # YOUR CODE HERE
    raise NotImplementedError
'''

SOLUTION = '''
import numpy as np

def discounted_returns(rewards, gamma):
    """Return the discounted return of every step."""
    returns = np.zeros(len(rewards))
    running = 0.0
    for t in reversed(range(len(rewards))):
        running = rewards[t] + gamma * running
        returns[t] = running
    return returns

def greedy_action(q_values, state):
    best = None
    best_value = -float("inf")
    for action, value in enumerate(q_values[state]):
        if value > best_value:
            best, best_value = action, value
    return best
'''

# The same code, with every name changed, comments added and the layout reformatted.
DISGUISED = '''
import numpy as np

def discounted_returns(rs, g):
    """My own work, honest."""
    out = np.zeros(len(rs))   # allocate
    acc = 0.0
    for i in reversed(range(len(rs))):
        # accumulate backwards
        acc = rs[i] + g * acc
        out[i] = acc
    return out

def greedy_action(table, s):
    pick = None
    top = -float("inf")
    for a, v in enumerate(table[s]):
        if v > top:
            pick, top = a, v
    return pick
'''

DIFFERENT = '''
import numpy as np

def discounted_returns(rewards, gamma):
    """Return the discounted return of every step."""
    powers = gamma ** np.arange(len(rewards))
    return np.array([np.sum(powers[: len(rewards) - t] * np.asarray(rewards[t:])) for t in range(len(rewards))])

def greedy_action(q_values, state):
    return int(np.argmax(q_values[state]))
'''


def test_normalise_renames_and_drops_layout():
    a = [t.text for t in normalise("total = total + 1  # add\nname = 'x'\n")]
    b = [t.text for t in normalise("s=s+2\n\n\nother = \"y\"   \n")]
    assert a == b == ["V", "=", "V", "+", "L", "V", "=", "L"]
    assert [t.text for t in normalise("for x in y:\n    pass\n")] == ["for", "V", "in", "V", ":", "pass"]


def test_normalise_keeps_line_numbers_and_survives_broken_code():
    tokens = normalise("%matplotlib inline\n!pip install gym\nx = 1\ndef f(:\n  y = 'open\nz = 2\n")
    assert (tokens[0].text, tokens[0].line) == ("V", 3)
    assert ("V", 6) in [(t.text, t.line) for t in tokens]


def test_winnowing_picks_one_fingerprint_per_window():
    tokens = normalise(SOLUTION)
    k, w = 5, 4
    prints = fingerprints(tokens, k, w)
    positions = sorted(p for ps in prints.values() for p in ps)
    # Every window of w consecutive k-grams holds a chosen position.
    n = len(tokens) - k + 1
    assert all(any(start <= p < start + w for p in positions) for start in range(n - w + 1))
    assert fingerprints(tokens[:3], k, w) == {}
    assert fingerprints(tokens, k, w) == prints  # deterministic


def test_copied_code_is_found_despite_renaming():
    pairs = find_similar({"ana": SOLUTION, "ben": DISGUISED, "cat": DIFFERENT}, TEMPLATE, k=10, w=5,
                         threshold=0.5)
    assert [(p.a, p.b) for p in pairs] == [("ana", "ben")]
    pair = pairs[0]
    assert pair.similarity > 0.9 and pair.a_coverage > 0.9 and pair.b_coverage > 0.9
    assert pair.fragments
    frag = pair.fragments[0]
    assert "running = rewards[t] + gamma * running" in frag.a_text
    assert "acc = rs[i] + g * acc" in frag.b_text
    lines_a = SOLUTION.splitlines()
    assert lines_a[frag.a_lines[0] - 1: frag.a_lines[1]] == frag.a_text.splitlines()


def test_the_template_alone_is_not_similarity():
    # Two students who only added one line to the template share almost nothing that counts.
    only_template = TEMPLATE + "\nprint('done')\n"
    assert find_similar({"ana": only_template, "ben": only_template}, TEMPLATE, k=5, w=4, threshold=0.0) == []
    # What is left is the k-grams that straddle the template's end and the new line.
    (tiny,) = find_similar({"ana": only_template, "ben": only_template}, TEMPLATE, k=5, w=4, min_shared=1)
    assert tiny.shared < 3 and "print('done')" in tiny.fragments[0].a_text
    # Without the template, the same two are identical all through.
    (pair,) = find_similar({"ana": only_template, "ben": only_template}, "", k=5, w=4)
    assert pair.similarity == 1.0 and pair.shared > 10


def test_common_code_shared_by_many_is_ignored():
    boiler = "env = make_env(seed)\nobs, info = env.reset(seed=seed)\nfor step in range(steps):\n" \
             "    obs, reward, done, trunc, info = env.step(policy(obs))\n"
    subs = {f"s{i}": boiler + f"\nx{i} = [{i}] * {i}\n" for i in range(6)}
    assert find_similar(subs, "", k=5, w=4, threshold=0.1, max_shared=3) == []
    assert len(find_similar(subs, "", k=5, w=4, threshold=0.1, max_shared=10)) == 15


def test_threshold_and_argument_checks():
    pairs = find_similar({"ana": SOLUTION, "ben": DISGUISED}, TEMPLATE, k=10, w=5, threshold=1.0)
    assert pairs == [] or pairs[0].similarity == 1.0
    with pytest.raises(ValueError, match="k and w"):
        find_similar({}, "", k=0)
    with pytest.raises(ValueError, match="threshold"):
        find_similar({}, "", threshold=1.5)
    assert find_similar({}, "") == []
    assert find_similar({"solo": SOLUTION}, "") == []


def test_results_are_deterministic_and_sorted():
    subs = {"zed": SOLUTION, "amy": DISGUISED, "bob": SOLUTION, "cat": DIFFERENT}
    first = find_similar(subs, TEMPLATE, k=10, w=5)
    assert first == find_similar(dict(reversed(list(subs.items()))), TEMPLATE, k=10, w=5)
    # Renaming and comments change nothing: all three are identical once normalised.
    assert [(p.a, p.b, p.similarity) for p in first] == [("amy", "bob", 1.0), ("amy", "zed", 1.0),
                                                        ("bob", "zed", 1.0)]


def test_hundreds_of_submissions_are_fast():
    rng = random.Random(7)
    words = ["alpha", "beta", "gamma", "delta", "eps", "zeta", "eta", "theta"]

    def random_solution() -> str:
        lines = []
        for _ in range(60):
            a, b, c = rng.sample(words, 3)
            op = rng.choice(["+", "-", "*", "//", "%"])
            shape = rng.randrange(4)
            if shape == 0:
                lines.append(f"{a} = {b} {op} {rng.randrange(100)}")
            elif shape == 1:
                lines.append(f"for {a} in range({b}):\n    {c} {op}= {a}")
            elif shape == 2:
                lines.append(f"if {a} > {b}:\n    {c} = [{a}, {b}]")
            else:
                lines.append(f"{a} = {b}({c}, key={rng.randrange(9)})")
        return "\n".join(lines) + "\n"

    subs = {f"s{i:03d}": random_solution() for i in range(300)}
    subs["s900"] = subs["s042"]
    started = time.monotonic()
    pairs = find_similar(subs, "", threshold=0.5)
    assert time.monotonic() - started < 30
    assert [(p.a, p.b) for p in pairs] == [("s042", "s900")]


# -- what the student wrote ------------------------------------------------------------


def test_solution_code_leaves_out_template_cells(tmp_path):
    template = make_notebook([("markdown", "# HW"), "import numpy as np", "def f(x):\n    raise NotImplementedError"])
    student = make_notebook([("markdown", "# HW"), "import numpy as np   ", "def f(x):\n    return x * 2",
                             "print(f(3))", ""])
    code = solution_code(student, template)
    assert "import numpy" not in code
    assert "# cell 2\ndef f(x):\n    return x * 2\n" in code
    assert "# cell 3\nprint(f(3))" in code
    everything = solution_code(dict(student), None)
    assert "import numpy as np" in everything


def test_collect_solution_code_skips_unreadable_notebooks(tmp_path):
    template = make_notebook(["import numpy as np"], tmp_path / "hw.ipynb")
    make_notebook(["import numpy as np", "x = 1"], tmp_path / "ana.ipynb")
    (tmp_path / "ben.ipynb").write_text("this is not json")
    code = collect_solution_code({"ana": tmp_path / "ana.ipynb", "ben": tmp_path / "ben.ipynb"},
                                 tmp_path / "hw.ipynb")
    assert code == {"ana": "# cell 2\nx = 1\n"}
    assert template_code(tmp_path / "hw.ipynb") == "import numpy as np"
    assert template_code(tmp_path / "missing.ipynb") == ""
    assert isinstance(template, nbformat.NotebookNode)
