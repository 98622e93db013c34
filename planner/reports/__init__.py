"""planner.reports: what a reply becomes for people and files.

* :mod:`~planner.reports.summary`     text summaries of replies, the batch's summary rows and
  ``summary.csv``;
* :mod:`~planner.reports.replyfiles`  a reply written to and read back from ``.json``, ``.npz``
  or ``.csv``;
* :mod:`~planner.reports.plot`        figures of plans, envelope sweeps, flights and studies
  (matplotlib, imported inside the functions only).
"""
