"""swarmx coordinator package."""
