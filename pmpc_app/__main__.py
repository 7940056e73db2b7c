import sys

from pmpc_app.cli import main

sys.exit(main())
