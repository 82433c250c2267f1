"""The simulator side: LIBERO's suites and scenes, drawing their cameras, and the memory a scene holds."""
