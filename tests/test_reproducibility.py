"""CI's reproducibility check: the smoke benchmark on the oracle, then verify re-runs a sample of it."""

import pytest

from evabench.audit.verify import verify_run
from evabench.harness.run import run_benchmark
from tests.helpers import REPO, SMOKE

ORACLE = REPO / "submissions" / "oracle"


@pytest.mark.slow
def test_smoke_benchmark_on_the_oracle_reproduces(tmp_path):
    out = tmp_path / "oracle-smoke"
    summary = run_benchmark(SMOKE, ORACLE, out, workers=2, only="suite=libero_spatial", frames=False)
    spatial = summary["suites"]["libero_spatial"]
    assert set(spatial["variations"]) == {"rotation", "illumination", "patch"}
    assert spatial["clean"]["episodes"] == 2
    report = verify_run(out, 6)
    assert not report.problems and not report.warnings
    assert len(report.rows) == 6 and report.ok
