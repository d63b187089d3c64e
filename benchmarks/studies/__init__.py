"""Study scripts: each measures one figure the docs show, run as ``python -m benchmarks.studies.NAME``.

They sit beside the harness, not in it: nothing in :mod:`benchmarks` imports a study. With
``--out results/studies/NAME.md`` a study also keeps its output (:mod:`benchmarks.studies.output`),
which the documentation generator (:mod:`benchmarks.docs`) embeds.
"""
