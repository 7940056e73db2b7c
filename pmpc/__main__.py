"""``python -m pmpc``: the ``pmpc`` command (the app layer, :mod:`pmpc_app.cli`)."""

import sys

from pmpc_app.cli import main

sys.exit(main())
