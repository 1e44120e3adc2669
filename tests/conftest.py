"""Session-wide test set-up.

Every process a test starts inherits ``HANES_TEST_SESSION``, so the leftover-process
checks (``runtime_helpers.hosts_running``) count this session's processes only, and an
experiment running beside the suite on the same machine does not fail it.
"""

import os
import time

os.environ.setdefault("HANES_TEST_SESSION", f"{os.getpid()}-{time.time_ns()}")
