"""service: dockplan's plans over Eclipse Zenoh request/reply.

Modules (import what you use; nothing heavy is imported here):

* :mod:`service.protocol`  the keys, plan ids, JSON bodies; :func:`~service.protocol.split` /
  :func:`~service.protocol.join` of the parts of ``reply.max_bytes``;
* :mod:`service.handler`   the pure handler: :func:`~service.handler.handle` (bytes in, bytes
  out), :func:`~service.handler.prepare` (validate, in the serving process),
  :func:`~service.handler.answer` (in a worker) and :func:`~service.handler.finish` (name the plan);
* :mod:`service.pool`      worker processes, bounded queue, deadlines, crash recovery;
* :mod:`service.batch`     the runners of many plans (planner.analyses.runner.PlanMany): the
  worker pool, or every live instance over Zenoh; one plan at a time over Zenoh;
* :mod:`service.serve`     the Zenoh shell: queryables, liveliness, leader election, ``main``;
* :mod:`service.client`    :func:`~service.client.plan`, :func:`~service.client.plan_many`,
  :func:`~service.client.service_info`, :func:`~service.client.discover`;
* :mod:`service.bench`     overhead and throughput (``cli.py bench --only service``);
* :mod:`service.testing`   fake plan functions, loopback configurations, a throw-away PKI.

Deployment, keys and security: service/DEPLOY.md.
"""
__all__ = ["protocol", "handler", "pool", "batch", "serve", "client", "bench", "testing", "settings"]
