"""Where things are, for tests in any folder of tests/ (imported as ``_paths``)."""

import os
from pathlib import Path

TESTS = Path(__file__).resolve().parent          # tests/
REPO = TESTS.parent                               # the project checkout
# the real sample data beside the project (a user's clone has none: tests using it skip)
SHARED_DATA = Path(os.environ.get("HOFLOW_SHARED_DATA", REPO.parent / "shared" / "data"))
