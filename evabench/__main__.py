"""`python -m evabench`, as `evabench`."""

import sys

from evabench.cli import main

sys.exit(main())
