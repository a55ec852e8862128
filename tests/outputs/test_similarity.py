"""Tests for grader/outputs/similarity.py: normalisation, winnowing, template exclusion, fragments, scale."""

from __future__ import annotations

import random
import time

import nbformat
import pytest
from conftest import make_notebook

from grader.outputs.similarity import (
    collect_solution_code,
    compare,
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


# -- padding, groups (issue 23, B3) -----------------------------------------------------

PADDED = '''
import numpy as np
0

def discounted_returns(rewards, gamma):
    """Return the discounted return of every step."""
    "my own notes"
    returns = (np.zeros(len(rewards)))
    0
    unused = 12
    running = 0.0
    pass
    for t in reversed(range(len(rewards))):
        running = ((rewards[t]) + gamma * running)
        ...
        returns[t] = running
        if False:
            print("never")
    return returns
    0

def greedy_action(q_values, state):
    best = None
    id(0)
    best_value = -float("inf")
    for action, value in enumerate(q_values[state]):
        0
        if value > best_value:
            best, best_value = action, value
            q_values
    return best
'''


def test_no_op_padding_and_respellings_do_not_change_the_normal_form():
    assert [t.text for t in normalise(PADDED)] == [t.text for t in normalise(SOLUTION)]
    assert [t.text for t in normalise("x = 1\nx += 2\ny = [x]\ny[0] -= 1\n")] == \
        [t.text for t in normalise("x = 1\nx = x + 2\ny = [x]\ny[0] = y[0] - 1\n")]
    # A body that is nothing but padding reads as `pass`, as an honest empty body does.
    assert [t.text for t in normalise("for x in y:\n    0\n    'note'\n")] == ["for", "V", "in", "V", ":", "pass"]
    # Assignments at the top level are what a notebook defines: even unused ones count.
    assert [t.text for t in normalise("ANSWER = 42\n")] == ["V", "=", "L"]


def test_the_normal_form_keeps_each_statement_on_its_own_lines():
    tokens = normalise(PADDED)
    lines = PADDED.splitlines()
    for token in tokens:
        assert 1 <= token.line <= token.end_line <= len(lines)
    running = [t for t in tokens if t.text == "V" and "running = ((rewards[t])" in lines[t.line - 1]]
    assert running, "the loop's statement keeps its line"
    (pair,) = find_similar({"ana": SOLUTION, "ben": PADDED}, TEMPLATE, k=10, w=5)
    assert pair.similarity == 1.0
    for frag in pair.fragments:
        assert lines[frag.b_lines[0] - 1: frag.b_lines[1]] == frag.b_text.splitlines()


def test_a_cell_that_does_not_parse_is_tokenized_alone():
    broken = "# cell 1\nx = !ls\n0\ny = x\n\n# cell 2\n" + PADDED
    tokens = normalise(broken)
    # The second cell is read in the normal form, the first as tokens (its lone `0` dropped all the same).
    assert [t.text for t in tokens if t.line > 6] == [t.text for t in normalise(PADDED)]
    assert "L" not in [t.text for t in tokens if t.line <= 4]
    assert {t.line for t in tokens if t.line <= 4} >= {4}


def _random_code(rng: random.Random, lines: int = 40) -> str:
    """Code of one student's own: statements of varied shapes (once normalised, few runs of 10 tokens repeat)."""
    words = [f"{rng.choice('abcdefgh')}{rng.randrange(1000)}" for _ in range(10)]

    def expr() -> str:
        parts = [rng.choice(words) if rng.random() < 0.6 else str(rng.randrange(100)) for _ in range(rng.randint(1, 4))]
        text = parts[0]
        for part in parts[1:]:
            text += f" {rng.choice(['+', '-', '*', '/', '%', '**'])} {part}"
        if rng.random() < 0.7:
            return text
        return f"{rng.choice(words)}({text}{', ' + expr() if rng.random() < 0.3 else ''})"

    out = []
    for _ in range(lines):
        a, b = rng.sample(words, 2)
        out.append(rng.choice([f"{a} = {expr()}", f"for {a} in range({expr()}):\n    {b} = {expr()}",
                               f"if {expr()} > {expr()}:\n    {a} = [{expr()}]", f"{a}[{expr()}] = {expr()}"]))
    return "\n".join(out) + "\n"


def test_a_source_copied_by_many_is_a_cluster_not_nothing():
    rng = random.Random(3)
    subs = {f"h{i:02d}": _random_code(rng) for i in range(30)}
    subs.update({f"c{i:02d}": SOLUTION if i % 2 else PADDED for i in range(12)})
    group = {f"c{i:02d}" for i in range(12)}
    # Twelve holders of each fingerprint are more than max_shared: no pair, as before ...
    assert not [p for p in find_similar(subs, TEMPLATE, k=10, w=5) if p.a in group or p.b in group]
    # ... but one cluster.
    found = compare(subs, TEMPLATE, k=10, w=5)
    (cluster,) = found.clusters
    assert set(cluster.members) == group and len(cluster.similarity) == 11
    assert all(value == 1.0 for _, value in cluster.similarity)
    assert cluster.shared and cluster.shared[0].holders == 12
    source = subs[cluster.source].splitlines()
    assert all(source[s.lines[0] - 1: s.lines[1]] == s.text.splitlines() for s in cluster.shared)
    assert found.pairs == find_similar(subs, TEMPLATE, k=10, w=5)
    # Below the threshold, or with a smaller group than asked for, there is none.
    assert compare(subs, TEMPLATE, k=10, w=5, min_cluster=13).clusters == []
    with pytest.raises(ValueError, match="at least 3"):
        compare(subs, TEMPLATE, min_cluster=2)


def test_random_classes_form_no_cluster_and_compare_is_fast():
    rng = random.Random(11)
    subs = {f"s{i:03d}": _random_code(rng, 60) for i in range(300)}
    subs.update({f"t{i:02d}": subs["s042"] for i in range(3)})
    started = time.monotonic()
    found = compare(subs, "")
    assert time.monotonic() - started < 30
    assert [c.members for c in found.clusters] == [("s042", "t00", "t01", "t02")]
