"""swarmx transport package."""
