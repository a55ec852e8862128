"""The portal's pages, one module per audience: students, staff, written answers, regrade requests.

Each module registers its routes on the application (:func:`register`); none imports another view or the
application factory.
"""
