"""What a TA downloads, turned into submissions: notebooks, folders, zips and LMS exports.

May import: :mod:`grader.core`, :mod:`grader.course`.
"""

from grader._moved import forward_attributes

# 0.1's module ``grader.intake`` is now ``grader.intake.downloads``: its names still resolve here, with a warning.
__getattr__ = forward_attributes("grader.intake", "grader.intake.downloads")
