"""pmpc: privacy-preserving model predictive control for robot platoons.

This shared package holds what every part of the system agrees on:

- ``pmpc.wire``: sans-IO wire formats (rosserial frames, coordinator
  messages, packed Paillier ciphertexts): pure encode/decode and state
  machines, no ports or sockets.
- ``pmpc.control``: the plaintext control mathematics (platoon QP, dual
  solvers, the AUTOTRAC baseline). The coordinator never imports it.
- ``pmpc.crypto``: Paillier helpers shared by the fleet owner, the robots and
  the coordinator (key fingerprints, ciphertext validation).

The deployable parts are the sibling top-level packages ``onboard``,
``coordinator``, ``plant_sim`` and ``hw_config``; the ``pmpc`` command, the
demo and the benchmarks stand above them all in ``pmpc_app`` (this package
never imports it; ``python -m pmpc`` only hands over to it).
"""

__version__ = "0.8.0"
