"""Code that runs inside the sandbox, in the student's process: the trust boundary's far side.

Owns: the IPython shell that executes the notebook's cells and answers the grader's plain-data requests
(:mod:`~grader.inside.shell`), and the student side of the RL protocols' played-ahead trainings
(:mod:`~grader.inside.rl_side`). Nothing here decides a score: whatever it sends back is data the grader
validates.

May import: the standard library, numpy, torch, gymnasium, :mod:`grader.core` and :mod:`grader.envs`
(a test enforces it). Never the checks, the reference, the gradebook or anything that grades.
"""
