"""`python -m evabench.cli`, as `evabench`."""

import sys

from evabench.cli import main

sys.exit(main())
