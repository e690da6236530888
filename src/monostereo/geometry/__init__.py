"""Pure-numpy geometry core on SI floats: no I/O, no printing.

Modules: :mod:`rotation`, :mod:`angles`, :mod:`camera`, :mod:`pose`, :mod:`intersection`, :mod:`kepler`,
:mod:`trajectory`, :mod:`rotating_body`.
"""
