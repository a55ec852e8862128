"""``rlgrade validate --mutants``: do the checks notice a wrong answer?

The reference implementation (``reference_solutions/NAME/reference.py``) and,
for an assignment with training checks, the answers of the solution notebook
(the code inside its ``### BEGIN SOLUTION`` regions) are mutated one small
change at a time, the way a student's bug would change them
(:mod:`grader.authoring.mutants.operators`): ``>=`` to ``>``, ``n`` to ``n+1``, ``max``
to ``min``, ``argmax`` to ``argmin``, ``sum`` to ``mean``, a term dropped, an
operator swapped. Each mutant plays the student: the assignment's checks run
against it in this process (:mod:`grader.authoring.mutants.run`): the unit checks that
run the mutated function, then, within the budget, the training checks that
run it, declared ones included (the grader's training loop with the mutant's
agent or losses).

A mutant is ``killed`` when some check gives it less than full marks
(:attr:`MutantResult.by_training` when only a training check does),
``survived`` when every check it reaches passes (a bug the checks would let
through, or an equivalent change), ``timeout`` when its unit checks run too
long (a grader would time out too, so it counts as caught), ``error`` when the
mutated module does not even import, ``no-coverage`` when no check runs the
function it is in, and ``unjudged`` when only training checks run it and the
budget did not let them. Checks that fail on the unmutated code (they read
notebook variables the reference module does not define) and checks slower
than ``max_check_seconds`` are left out and reported (:mod:`grader.authoring.mutants.report`).
"""

from grader.authoring.mutants.operators import Mutation, generate_mutations
from grader.authoring.mutants.operators import _mutated as _mutated  # for the tests of the operators
from grader.authoring.mutants.operators import _sites as _sites
from grader.authoring.mutants.report import DETECTED, MUTANT_STATUSES, MutantResult, MutationReport, QuestionScore
from grader.authoring.mutants.run import SOURCES, mutation_report

__all__ = [
    "DETECTED", "MUTANT_STATUSES", "SOURCES", "MutantResult", "Mutation", "MutationReport", "QuestionScore",
    "generate_mutations", "mutation_report",
]
