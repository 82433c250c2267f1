"""Training data: expert demonstrations and the configurations a run's search found, as a demonstration plan."""
