"""swarmx deploy package."""
