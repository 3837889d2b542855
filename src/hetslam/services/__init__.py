"""The service runtimes: tracker, mapper, accelerator worker, worker pool, feed, recorder, topology,
router, health, and the process, config and log plumbing they share. They import the wire
(hetslam.transport) and the core; neither imports them. services/*/ at the repository root holds
each service's Dockerfile and entry point."""
