"""The portal's pages, one module per audience: students, staff, written answers, regrade requests.

Each module defines its routes (a Flask blueprint, or an ``install(app)`` the factory calls), guards them
with :mod:`grader.portal.auth` and reaches the store, the gradebook and the assignments through
:func:`grader.portal.context.portal`. None imports the application factory; the staff pages reuse two
helpers of the student and written-answer pages.
"""
