"""`python -m evabench.cli`, as `evabench`."""

from evabench.cli import leave, main

leave(main())
