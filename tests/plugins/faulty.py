"""Toy policies for the policy-protocol tests: one that behaves, and one per fault."""

from __future__ import annotations

import time

import numpy as np

from evabench.policy import PolicyInterface


class GoodPolicy:
    """Moves the gripper towards a fixed point above the table; deterministic."""

    interface = PolicyInterface(proprio=True)

    def __init__(self, gain: float = 5.0):
        self.gain = gain
        self.seed = None

    def reset(self, task):
        self.seed = task.seed

    def act(self, observation):
        target = np.array([0.0, 0.0, 1.1])
        delta = np.clip(self.gain * (target - observation.proprio["eef_pos"]), -1, 1)
        return np.concatenate([delta, [0.0, 0.0, 0.0, -1.0]])


class ChunkPolicy(GoodPolicy):
    """Returns a chunk of 4 actions, of which 2 are executed."""

    interface = PolicyInterface(proprio=True, execute_steps=2)

    def act(self, observation):
        one = super().act(observation)
        return np.stack([one * (1 - 0.1 * i) for i in range(4)])


class BatchPolicy(GoodPolicy):
    def act_batch(self, observations, tasks):
        return [self.act(o) for o in observations]


class WrongBatchPolicy(GoodPolicy):
    def act_batch(self, observations, tasks):
        return [-self.act(o) for o in observations]


class OldBatchPolicy(GoodPolicy):
    """Batches the way the README once said, act_batch(observations): right here only as it keeps no state."""

    def act_batch(self, observations):
        return [self.act(o) for o in observations]


class RaisingPolicy(GoodPolicy):
    def act(self, observation):
        raise RuntimeError("model exploded")


class NaNPolicy(GoodPolicy):
    def __init__(self, after: int = 0):
        super().__init__()
        self.after = after
        self.calls = 0

    def act(self, observation):
        self.calls += 1
        action = super().act(observation)
        if self.calls > self.after:
            action[2] = np.nan
        return action


class WrongShapePolicy(GoodPolicy):
    def act(self, observation):
        return np.zeros(6)


class SlowPolicy(GoodPolicy):
    def __init__(self, seconds: float = 5.0):
        super().__init__()
        self.seconds = seconds

    def act(self, observation):
        time.sleep(self.seconds)
        return super().act(observation)


class StochasticPolicy(GoodPolicy):
    """Declares itself deterministic but draws fresh entropy every episode."""

    def reset(self, task):
        self.rng = np.random.default_rng()

    def act(self, observation):
        return np.clip(super().act(observation) + self.rng.normal(0, 0.1, 7), -1, 1)


class BrokenConstructor:
    def __init__(self):
        raise OSError("weights.pt not found")


class NotAPolicy:
    def reset(self, task):
        pass


class DyingPolicy(GoodPolicy):
    """Kills its own process the first time it acts (the marker file remembers across processes)."""

    def __init__(self, marker: str):
        super().__init__()
        self.marker = marker

    def act(self, observation):
        import os
        from pathlib import Path

        if not Path(self.marker).exists():
            Path(self.marker).write_text("died once")
            os._exit(3)
        return super().act(observation)


class StillPolicy(GoodPolicy):
    """Holds the arm still with the gripper open, so every episode fails; its episodes named in `error_in`
    (run keys) end as errors instead."""

    def __init__(self, error_in: tuple[str, ...] = ()):
        super().__init__()
        self.error_in = frozenset(error_in)
        self.episode = ""

    def reset(self, task):
        self.episode = task.episode

    def act(self, observation):
        if self.episode in self.error_in:
            raise RuntimeError(f"told to fail in {self.episode}")
        return np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0])


class ClosingPolicy(GoodPolicy):
    """Writes a file named by its process and how often it was closed; `fault` makes close raise or hang."""

    def __init__(self, folder: str, fault: str = ""):
        super().__init__(gain=4.0)
        self.folder, self.fault, self.closed = folder, fault, 0

    def close(self):
        import os
        from pathlib import Path

        self.closed += 1
        Path(self.folder, f"closed-{os.getpid()}").write_text(str(self.closed))
        if self.fault == "raise":
            raise RuntimeError("close exploded")
        if self.fault == "hang":
            time.sleep(3600)


class ClosingBatchPolicy(ClosingPolicy):
    def act_batch(self, observations, tasks):
        return [self.act(o) for o in observations]


class KillingPolicy(GoodPolicy):
    """Kills its process every time it acts."""

    def act(self, observation):
        import os

        os._exit(3)


class FlakyOraclePolicy:
    """The oracle, except that it raises while the file `fault` exists: a fault that passes (an oracle call that
    timed out on a starved machine), with nothing in its kwargs to tell the runs apart."""

    interface = PolicyInterface(cameras=(), proprio=True, privileged=True, deterministic=True)

    def __init__(self, fault: str):
        from evabench.policies.oracle import OraclePolicy

        self.oracle, self.fault = OraclePolicy(), fault

    def reset(self, task):
        self.oracle.reset(task)

    def act(self, observation):
        from pathlib import Path

        if Path(self.fault).exists():
            raise RuntimeError("a passing fault")
        return self.oracle.act(observation)


class OnceSlowPolicy(GoodPolicy):
    """Runs past its call timeout once, the first time it acts where `marker` does not exist yet (a loaded
    machine's slow moment); acts at once from then on."""

    def __init__(self, marker: str, seconds: float = 3.0):
        super().__init__(gain=4.0)
        self.marker, self.seconds = marker, seconds

    def act(self, observation):
        from pathlib import Path

        if not Path(self.marker).exists():
            Path(self.marker).write_text("slow once")
            time.sleep(self.seconds)
        return super().act(observation)


class WaitingPolicy(GoodPolicy):
    """Loads slowly: its constructor waits until the file `marker` exists (at most a minute, then it fails)."""

    def __init__(self, marker: str):
        from pathlib import Path

        super().__init__(gain=4.0)
        for _ in range(600):
            if Path(marker).exists():
                return
            time.sleep(0.1)
        raise RuntimeError(f"{marker} never appeared")
