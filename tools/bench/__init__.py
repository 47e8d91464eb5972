"""``minwarp bench``: run time against error for minimal warping and every competitor (paper §6).

- :mod:`tools.bench.suite` runs the scenes and methods and times them (Table 1, Table 2, the
  warp against the optimum pass);
- :mod:`tools.bench.sweeps` the Pareto sweeps over p, pilots K, tile size and sample count;
- :mod:`tools.bench.stress` the numerical stress section;
- :mod:`tools.bench.gi` Table 3 with ``--shading gi`` (shading once against shading every sample);
- :mod:`tools.bench.report` the JSON, Markdown tables and PNG plots.
"""
