"""planner.analyses: studies that plan many requests and read their replies (no NLP of their own).

* :mod:`~planner.analyses.cases`       CASES files (JSON lines or a folder of ``*.json``) read,
  validated and written; a request file read; the command line's request overrides;
* :mod:`~planner.analyses.runner`      the one runner protocol :class:`~planner.analyses.runner.PlanMany`
  (requests in, replies out as they come, a way to stop) and the resumable batch of a CASES
  file on any runner (:func:`~planner.analyses.runner.run_batch`);
* :mod:`~planner.analyses.envelope`    the contact-envelope sweep (a full factorial of capture
  requests);
* :mod:`~planner.analyses.boundary`    the largest closing speed (lateral speed, rate,
  separation speed) captured per case, by bracketing, with the binding limit;
* :mod:`~planner.analyses.montecarlo`  capture probability under dispersed contact states and
  vehicles, with confidence intervals, margins and worst cases;
* :mod:`~planner.analyses.faults`      failed drives in the studies: ``--faults`` lists (every
  single fault, or a list at once), a request given faults (a locked leg's start kept still);
* :mod:`~planner.analyses.studies`     the settings of the studies (``studies.toml``).

They plan through a runner passed in, of the :class:`~planner.analyses.runner.PlanMany`
protocol only (the service's local worker pool or running instances over Zenoh: both in
``service.batch``), never through the solver directly and never importing the service.
"""
