"""Benchmarks that print tables (`hetslam bench ...`): tooling above every layer, since a benchmark
measures the accel jobs beside what uses them (the initializer, the simulator's frames, cv2's ORB).
No library module imports this package."""
