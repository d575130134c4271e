"""Offline evaluation: everything that flies a controller against the bundled plant in-process.

``simulate`` (the in-process closed loop: controller x nonlinear plant, no sockets),
``scenarios`` (hover-and-gust runs), ``compare`` (the paper's comparison, orchestrating
``scenario_config`` (the scenario file), ``scenario_build`` (reference, wind, pulses,
events), ``montecarlo`` (controllers x seeds in a process pool), ``stats`` (median,
interval, paired comparison) and ``report`` (metrics.json, table, plots)), ``metrics``
(tracking and attitude metrics), ``plots`` (comparison figures), ``design_report``
(``hmmpc design``: gamma, gains, poles, norms). The only part of `hmmpc_offboard` besides
``runtime.demo`` / ``runtime.simlink`` that imports `sim_bridge`; nothing of the flight path
imports this package.
"""
