"""Running a benchmark: the protocol's phases, the jobs and workers, one episode, its records and the summary,
resuming, the frame strips, the terminal, signals, the executors, and what a spec costs."""
