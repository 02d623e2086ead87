"""Reproducing the paper's experiments: ``mission bench``.

- :mod:`~mission.experiments.spec`: the benchmark's configuration, run specs, derived seeds;
- :mod:`~mission.experiments.records`: per-run records and their raw CSV/JSON files;
- :mod:`~mission.experiments.stats`: pure statistics (summaries, rank-sum tests with Holm's
  correction, bootstrap intervals, convergence bands);
- :mod:`~mission.experiments.claims`: the paper's section-6 claims and their verdicts;
- :mod:`~mission.experiments.reference`: the independent best-known reference costs;
- :mod:`~mission.experiments.runner`: execution inline, over processes or on Dask;
- :mod:`~mission.experiments.report`, :mod:`~mission.experiments.figures`: Markdown and plots;
- :mod:`~mission.experiments.pipeline`: run, store, and build the report from the stored data.

See ``docs/experiments.md``.
"""
