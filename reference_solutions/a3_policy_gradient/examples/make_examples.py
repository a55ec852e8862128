"""Write the example submissions of Assignment 3 used by the demo batch and by the tests.

Each example is the solution notebook with some answers replaced, as a student would hand it in
(no solution markers left):

* ``full_marks.ipynb``: every answer right.
* ``half_right.ipynb``: REINFORCE right (questions 1 to 6), the baseline and the bandit left
  unanswered, and a wrong choice in 10b.
* ``sign_flip.ipynb``: the known-wrong variant with the policy-gradient term's sign flipped in both
  losses: the unit checks of the loss name it, and the policy learns to drop the pole.
* ``broken.ipynb``: right answers, but the ``sample_actions`` cell has a syntax error (so the grader
  cannot play, and both learning checks fail) and the ``unbiased_baselines`` cell raises.

The scores they should get are in ``EXPECTED.md`` and asserted by ``tests/assignments/test_a3_content.py``.

    .venv/bin/python reference_solutions/a3_policy_gradient/examples/make_examples.py
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[2]))


def _variants():  # a module loaded by path
    name = "a3_policy_gradient_variants"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, HERE.parent / "variants.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


V = _variants()
STUB = V.STUB

HALF_RIGHT: dict[str, str | None] = {
    "compute_advantages": STUB,
    "compute_baseline_losses": STUB,
    "bandit_gradient_samples": STUB,
    # Leaves out option 3, the mean reward of an earlier, independent batch.
    "unbiased_baselines": "unbiased_baselines = {1, 2}",
}

BROKEN: dict[str, str | None] = {
    # A missing colon: the cell does not compile, so sample_actions is never defined.
    "sample_actions": """
        probs = np.asarray(probs, dtype=np.float64)
        actions = []
        for row in probs
            actions.append(np.random.choice(len(row), p=row))
        return np.array(actions)
    """,
    # A typo: the cell raises NameError, so unbiased_baselines is never defined.
    "unbiased_baselines": "unbiased_baselines = {1, 2, 3} | extra_options",
}

EXAMPLES: dict[str, dict[str, str | None]] = {
    "full_marks": {},
    "half_right": HALF_RIGHT,
    "sign_flip": V.SIGN_FLIP,
    "broken": BROKEN,
}


def build(name: str) -> nbformat.NotebookNode:
    """The example notebook ``name``, filled from the solution."""
    nb = V.fill(EXAMPLES[name])
    nbformat.validate(nb)
    return nb


def main() -> None:
    for name in EXAMPLES:
        path = HERE / f"{name}.ipynb"
        nbformat.write(build(name), path)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
