"""Where episodes run: in this process, in local worker processes, or on a Ray cluster."""

from evabench.harness.executors.local import BatchedExecutor, InlineExecutor, ProcessExecutor


def make_executor(kind: str, config, workers: int = 1, address: str | None = None, ray_timeout: float | None = None):
    if kind == "local":
        return InlineExecutor(config) if workers <= 1 else ProcessExecutor(config, workers)
    if kind == "batched":
        return BatchedExecutor(config)
    if kind == "ray":
        from evabench.harness.executors.ray import CONNECT_TIMEOUT, RayExecutor

        return RayExecutor(config, workers, address, CONNECT_TIMEOUT if ray_timeout is None else ray_timeout)
    raise ValueError(f"unknown executor '{kind}'")


__all__ = ["BatchedExecutor", "InlineExecutor", "ProcessExecutor", "make_executor"]
