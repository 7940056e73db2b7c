import sys

from pmpc.cli import main

sys.exit(main())
