"""The automatic design search (``softtrack tune``): the pure parts.

- :mod:`.space`: the free choices, the coarse grid and the refinement around an incumbent;
- :mod:`.evaluate`: one candidate designed, checked (cheapest first) and scored;
- :mod:`.pareto`: the objective vector, the Pareto front and the fastest certified choice;
- :mod:`.search`: the walk over the space on a runner;
- :mod:`.cluster`: the runners (this process, a local Dask cluster, an existing scheduler);
- :mod:`.explain`: why nothing certified, and what would relax it.

The stage adapter (config, artifacts, files) is :mod:`softtrack_cli.stages.tune_stage`.
"""
