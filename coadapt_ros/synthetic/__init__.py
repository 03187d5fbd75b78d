"""Our synthetic world: demonstrations, corrections, the simulated user, situations."""
