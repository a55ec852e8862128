"""What a TA downloads, turned into submissions: notebooks, folders, zips and LMS exports.

Owns: reading a download as Canvas, Moodle, Gradescope or plain files (:mod:`~grader.intake.downloads`),
extracting zips safely (:mod:`~grader.intake.archives`), the YAML subset of Gradescope's metadata
(:mod:`~grader.intake.yaml_subset`), the zip ``rlgrade submit`` writes (:mod:`~grader.intake.submission_zip`),
and :class:`~grader.intake.submissions.Submission` with :func:`~grader.intake.submissions.collect_submissions`.

May import: :mod:`grader.core`, :mod:`grader.course`.
"""

from grader._moved import forward_attributes

# 0.1's module ``grader.intake`` is now ``grader.intake.downloads``: its names still resolve here, with a warning.
__getattr__ = forward_attributes("grader.intake", "grader.intake.downloads")
