"""Study scripts: each measures one figure the docs show, run as ``python -m benchmarks.studies.NAME``.

They sit beside the harness, not in it: nothing in :mod:`benchmarks` imports them.
"""
