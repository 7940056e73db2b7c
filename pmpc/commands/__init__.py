"""Sub-commands of ``pmpc``: one module each (see :mod:`pmpc.cli`)."""
