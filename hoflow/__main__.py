import sys

from hoflow.cli import main

sys.exit(main())
