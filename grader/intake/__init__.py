"""What a TA downloads, turned into submissions: notebooks, folders, zips and LMS exports.

May import: :mod:`grader.core`, :mod:`grader.course`.
"""
