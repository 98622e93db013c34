"""planner.reports: what a reply becomes for people and files.

* :mod:`~planner.reports.summary`     text summaries of replies, the batch's summary rows and
  ``summary.csv``;
* :mod:`~planner.reports.replyfiles`  a reply written to and read back from ``.json``, ``.npz``
  or ``.csv``;
* :mod:`~planner.reports.plot`        figures of plans, envelope sweeps, flights and studies
  (matplotlib, imported inside the functions only);
* :mod:`~planner.reports.mechanism`   the model at a glance: parameters, kinematics and dynamics
  at a state with the limit registry's flags (``cli.py model``);
* :mod:`~planner.reports.text`        readable JSON, benchmark tables, a stdout kept clean of
  native output;
* :mod:`~planner.reports.bench`       benchmark sections run by name, their tables collected;
* :mod:`~planner.reports.exits`       the command line's exit codes, one table;
* :mod:`~planner.reports.options`     the command line's option values parsed (numbers, JSON, ``--set``).
"""
