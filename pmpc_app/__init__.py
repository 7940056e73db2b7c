"""The application layer above the towers: the ``pmpc`` command line and what it runs.

- ``pmpc_app.cli``: the ``pmpc`` command; its sub-commands live in ``pmpc_app.commands``
  (one module each, discovered at start-up);
- ``pmpc_app.demo``: the whole system hardware-in-the-loop (provision, simulator,
  coordinator, one onboard stack per robot), its metrics and report;
- ``pmpc_app.bench``: benchmarks that need more than one tower (fusion against the
  simulator, the network, real time).

Nothing below imports this package: ``onboard``, ``coordinator``, ``plant_sim``,
``hw_config`` and the shared ``pmpc`` (wire formats, control mathematics, crypto)
stand on their own, and a robot or a coordinator host needs only its tower.
"""
