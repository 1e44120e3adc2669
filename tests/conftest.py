"""Session-wide test set-up.

Every process a test starts inherits ``HANES_TEST_SESSION``, so the leftover-process
checks (``runtime_helpers.hosts_running``) count this session's processes only, and an
experiment running beside the suite on the same machine does not fail it.

A suite started in the background of a non-interactive shell has SIGINT ignored, and an
ignored signal is inherited across exec: the launchers that the Ctrl-C tests interrupt
would never see it.  So SIGINT is given back its default here.
"""

import os
import signal
import time

os.environ.setdefault("HANES_TEST_SESSION", f"{os.getpid()}-{time.time_ns()}")
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
