"""Sub-commands of ``pmpc``: one module each (see :mod:`pmpc_app.cli`)."""
